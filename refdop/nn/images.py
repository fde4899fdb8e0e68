"""The Q-network's input: a simulator's uint8 image as float32 in [0, 1] (Sec. 3.1)."""

from __future__ import annotations

import numpy as np


def to_float_obs(obs_u8: np.ndarray) -> np.ndarray:
    """uint8 observations [..., C, H, W] -> float32 in [0, 1]: obs_u8 / 255, exactly (one
    IEEE division per pixel, so every implementation gets the same bits)."""
    return obs_u8.astype(np.float32) / np.float32(255.0)
