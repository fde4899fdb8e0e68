"""Q-network checkpoints: one .npz with the architecture, the parameters and the run config.

Format version 1, the members of the .npz (no pickles; np.load(allow_pickle=False)):

    format            str    "refdop-qnet"
    format_version    int64  1
    obs_shape         int64 (3,)  (C, H, W)
    n_actions, conv_filters, hidden, conv_stride, conv_kernel, conv_pad    int64
    dtype             str    "float32" or "float64"
    param.<name>      the arrays of QNetwork.params (conv.w, conv.b, fc1.w, ...)
    config_json       str    JSON of the `config` dict (or null)
    extra_json        str    JSON of the `extra` dict (or null)

The file is written to a temporary name and renamed (refdop.storage.files.write_atomic),
so a crash never leaves a half-written checkpoint under the real name; `checkpoint_bytes`
gives the same bytes without a file, for a worker process to send to the one process
that writes. A sweep records the file's sha256 next to it, in <name>.sha256
(`sha256sum -c` format), and `verify_checkpoint` checks both before a resume trusts a
finished run's checkpoint; which run it belongs to is refdop.experiment.checkpoints' check.
config_json and extra_json are read within refdop.storage.jsonio's bounds.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
from typing import Any

import numpy as np

from refdop.errors import RefdopError
from refdop.nn.qnet import KERNEL, PAD, PARAM_NAMES, QNetwork
from refdop.storage import jsonio
from refdop.storage.files import write_atomic

FORMAT = "refdop-qnet"
FORMAT_VERSION = 1
_INTS = ("n_actions", "conv_filters", "hidden", "conv_stride", "conv_kernel", "conv_pad")


def _one_line(exc: BaseException) -> str:
    return " ".join(f"{type(exc).__name__}: {exc}".split())


def _json(name: str, d: dict | None) -> str:
    if d is not None and not isinstance(d, dict):
        raise RefdopError(f"save_checkpoint: {name} must be a dict or None, "
                          f"got {type(d).__name__}")
    try:
        return json.dumps(d, sort_keys=True, allow_nan=False)
    except (TypeError, ValueError) as exc:
        raise RefdopError(f"save_checkpoint: {name} is not JSON-serialisable "
                          f"({_one_line(exc)})") from None


def checkpoint_bytes(net: QNetwork, config: dict | None = None,
                     extra: dict | None = None) -> bytes:
    """The .npz bytes of `net` (architecture and parameters), `config` and `extra`: what
    `save_checkpoint` writes. config and extra must be JSON-serialisable dicts (e.g.
    refdop.config.to_dict(config))."""
    arrays: dict[str, Any] = {
        "format": np.array(FORMAT), "format_version": np.array(FORMAT_VERSION, np.int64),
        "obs_shape": np.array(net.obs_shape, np.int64), "dtype": np.array(net.dtype.name),
        "n_actions": net.n_actions, "conv_filters": net.conv_filters, "hidden": net.hidden,
        "conv_stride": net.conv_stride, "conv_kernel": KERNEL, "conv_pad": PAD,
        "config_json": np.array(_json("config", config)),
        "extra_json": np.array(_json("extra", extra)),
    }
    for k in _INTS:
        arrays[k] = np.array(arrays[k], np.int64)
    for name in PARAM_NAMES:
        arrays[f"param.{name}"] = net.params[name]
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    return buf.getvalue()


def save_checkpoint(path: str | os.PathLike, net: QNetwork, config: dict | None = None,
                    extra: dict | None = None) -> str:
    """Write `net`, `config` and `extra` (`checkpoint_bytes`) to `path` (.npz); return the
    file's sha256 (hex), for `record_digest`.

    `path` is used as given (np.savez would otherwise append ".npz"). The file is fsync'd
    before the rename, with SIGINT and SIGTERM held; a failed or interrupted save removes
    its temporary file, and a target that is not a regular file is refused.
    """
    path = os.fspath(path)
    data = checkpoint_bytes(net, config, extra)
    write_atomic(path, data)
    return hashlib.sha256(data).hexdigest()


def file_digest(path: str | os.PathLike) -> str:
    """sha256 (hex) of the file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def digest_path(path: str | os.PathLike) -> str:
    """The digest file of a checkpoint: <path>.sha256, in `sha256sum` format."""
    return os.fspath(path) + ".sha256"


def record_digest(path: str | os.PathLike, digest: str) -> None:
    """Write <path>.sha256 ("<hex>  <name>", as `sha256sum -c` reads it), atomically."""
    path = os.fspath(path)
    line = f"{digest}  {os.path.basename(path)}\n".encode("ascii")
    write_atomic(digest_path(path), line)


def verify_checkpoint(path: str | os.PathLike, expect_obs_shape=None,
                      expect_n_actions=None, expect_extra: dict | None = None) -> str | None:
    """What is wrong with a finished run's checkpoint, in words, or None when it is sound:
    a regular file (not a link), matching the digest recorded when it was written, that
    loads, and whose `extra` holds every item of `expect_extra` (the run it belongs to)."""
    from refdop.storage.files import read_bytes

    path = os.fspath(path)
    if not os.path.lexists(path):
        return "it is missing"
    if os.path.islink(path) or not os.path.isfile(path):
        return "it is not a regular file"
    try:
        side = read_bytes(digest_path(path), 4096, "digest file")
        recorded = side.decode("ascii").split()[0] if side else ""
    except (RefdopError, UnicodeDecodeError, IndexError):
        recorded = ""
    if len(recorded) != 64 or any(c not in "0123456789abcdef" for c in recorded):
        return "its digest file is missing or unreadable"
    try:
        actual = file_digest(path)
    except OSError as exc:
        return f"it cannot be read ({_one_line(exc)})"
    if actual != recorded:
        return "it does not match the digest recorded when it was written"
    try:
        _, _, extra = load_checkpoint(path, expect_obs_shape, expect_n_actions)
    except RefdopError as exc:
        return f"it does not load ({exc})"
    for k, want in (expect_extra or {}).items():
        if extra.get(k) != want:
            got = extra.get(k)
            return (f"it belongs to another run ({k} {got!r}, this run's is {want!r})"
                    if got is not None else f"it does not say which run it belongs to (no {k})")
    return None


def load_checkpoint(path: str | os.PathLike, expect_obs_shape: tuple[int, ...] | None = None,
                    expect_n_actions: int | None = None
                    ) -> tuple[QNetwork, dict | None, dict]:
    """Read a checkpoint written by `save_checkpoint`: (net, config dict or None, extra dict).

    Everything is read and checked before the network is built, so a bad file never
    yields a half-loaded network. Any problem (missing, truncated or corrupt file,
    unknown format version, wrong shapes, or an architecture other than
    expect_obs_shape / expect_n_actions) raises RefdopError with one line naming the file.
    """
    path = os.fspath(path)

    def bad(problem: str) -> RefdopError:
        return RefdopError(f"checkpoint {path}: {problem}")

    if not os.path.isfile(path):
        raise bad("no such file")
    try:
        with np.load(path, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
    except Exception as exc:  # any failure to read (zip, zlib, npy header) is a corrupt file
        raise bad(f"not a readable .npz file ({_one_line(exc)})") from None
    if "format" not in data or str(data["format"]) != FORMAT:
        raise bad(f"not a refdop Q-network checkpoint (no format '{FORMAT}')")
    try:
        version = int(data["format_version"])
    except (KeyError, TypeError, ValueError):
        raise bad("format_version is missing or not an integer") from None
    if version != FORMAT_VERSION:
        raise bad(f"unknown format_version {version}; this refdop reads {FORMAT_VERSION}")
    for key in ("obs_shape", "dtype", "config_json", "extra_json", *_INTS,
                *(f"param.{n}" for n in PARAM_NAMES)):
        if key not in data:
            raise bad(f"member {key} is missing")
    try:
        arch = {k: int(data[k]) for k in _INTS}
        obs_shape = tuple(int(d) for d in data["obs_shape"])
        config = jsonio.loads(str(data["config_json"]), "config_json")
        extra = jsonio.loads(str(data["extra_json"]), "extra_json")
    except (TypeError, ValueError) as exc:
        raise bad(f"bad header ({_one_line(exc)})") from None
    if (arch["conv_kernel"], arch["conv_pad"]) != (KERNEL, PAD):
        raise bad(f"conv {arch['conv_kernel']}x{arch['conv_kernel']} pad {arch['conv_pad']}"
                  f", this refdop builds {KERNEL}x{KERNEL} pad {PAD}")
    if expect_obs_shape is not None and obs_shape != tuple(expect_obs_shape):
        raise bad(f"obs_shape {obs_shape}, expected {tuple(expect_obs_shape)}")
    if expect_n_actions is not None and arch["n_actions"] != expect_n_actions:
        raise bad(f"n_actions {arch['n_actions']}, expected {expect_n_actions}")
    if not all(d is None or isinstance(d, dict) for d in (config, extra)):
        raise bad("config_json and extra_json must hold JSON objects or null")
    try:
        net = QNetwork.from_params({n: data[f"param.{n}"] for n in PARAM_NAMES},
                                   obs_shape=obs_shape, n_actions=arch["n_actions"],
                                   conv_filters=arch["conv_filters"], hidden=arch["hidden"],
                                   conv_stride=arch["conv_stride"], dtype=str(data["dtype"]))
    except RefdopError as exc:
        raise bad(str(exc)) from None
    return net, config, extra if extra is not None else {}
