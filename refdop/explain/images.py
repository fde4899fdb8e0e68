"""The pictures of a walkthrough: the simulator's own images, as PNG bytes.

    obs      observe_u8(s_t), the network's input, enlarged (nearest neighbour: every
             pixel the network sees stays one visible square)
    render   render_rgb(s_t), the picture for people
    prev     render_rgb(s_{t-1}), the state pi^{i-1} acted in (Alg. 1 line 1)
    s2_<k>   render_rgb(s') of the k-th committed step of the call
"""

from __future__ import annotations

import base64
import io

import numpy as np
from PIL import Image

OBS_SIDE = 256  # the enlarged network input, pixels
RENDER = 256
SMALL = 128


def png(rgb: np.ndarray) -> bytes:
    """uint8 [H, W, 3] (or [H, W]) -> PNG bytes."""
    buf = io.BytesIO()
    Image.fromarray(np.ascontiguousarray(rgb, np.uint8)).save(buf, format="PNG", optimize=True)
    return buf.getvalue()


def data_uri(data: bytes) -> str:
    return "data:image/png;base64," + base64.b64encode(data).decode("ascii")


def obs_picture(obs_u8: np.ndarray) -> np.ndarray:
    """observe_u8's [C, H, W] as an image [H', W', 3] (C = 1: grey; C = 3: RGB; else the
    first three channels), each pixel enlarged to an integer number of pixels."""
    c = obs_u8.shape[0]
    img = np.repeat(obs_u8[:1], 3, 0) if c == 1 else obs_u8[:3]
    img = np.transpose(img, (1, 2, 0))
    f = max(1, OBS_SIDE // max(img.shape[:2]))
    return np.repeat(np.repeat(img, f, 0), f, 1)


def pictures(sim, s_t, before, trace, steps) -> dict[str, bytes]:
    """The PNGs of the module docstring; `steps` the committed (d, h) of `trace`."""
    out = {"obs": png(obs_picture(sim.observe_u8(s_t))),
           "render": png(sim.render_rgb(s_t, size=RENDER))}
    if before is not None:
        out["prev"] = png(sim.render_rgb(before[0], size=SMALL))
    for k, (d, h) in enumerate(steps):
        out[f"s2_{k}"] = png(sim.render_rgb(trace.s2[d, h - 1], size=SMALL))
    return out
