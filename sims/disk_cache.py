"""Arrays that take seconds to compute, computed once per machine and read back after.

fetch's inverse-kinematics table and the exact solver's transition table are pure
functions of the code and a few constants, yet every process that builds fetch (each
worker of a sweep, each seed of a parallel run) would compute them again. `cached`
stores them as one .npz per (name, key, source digest):

    REFDOP_CACHE_DIR   the directory (default: $XDG_CACHE_HOME/refdop, else
                       ~/.cache/refdop); "off" computes every time and writes nothing

The file name holds a sha256 of the caller's key and of the source files the arrays
come from (`deps`, glob patterns as in sims.cache_guard), so changed code never reads an
old table. A file that cannot be read, or lacks an array, is computed again and
replaced; a directory that cannot be written is skipped silently. The arrays are bit
for bit what `make` returns (.npy keeps dtype, shape and bytes), so a cached run and a
fresh one give identical results.
"""

from __future__ import annotations

import hashlib
import os
import tempfile
from collections.abc import Callable

import numpy as np

from sims.cache_guard import digest

ENV = "REFDOP_CACHE_DIR"


def cache_dir() -> str | None:
    """The directory of the cached arrays, or None when caching is off."""
    d = os.environ.get(ENV)
    if d == "off":
        return None
    if d:
        return d
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return os.path.join(base, "refdop")


def path_of(name: str, key: str, deps: tuple[str, ...]) -> str | None:
    """Where `cached` keeps (name, key) for the current sources of `deps`."""
    d = cache_dir()
    if d is None:
        return None
    h = hashlib.sha256(f"{key}\n{digest(deps)}".encode()).hexdigest()[:32]
    return os.path.join(d, f"{name}-{h}.npz")


def _read(path: str, names: tuple[str, ...]) -> dict[str, np.ndarray] | None:
    try:
        with np.load(path, allow_pickle=False) as z:
            if set(z.files) != set(names):
                return None
            return {k: z[k] for k in names}
    except (OSError, ValueError, EOFError, KeyError):  # missing, torn or not a .npz
        return None


def _write(path: str, arrays: dict[str, np.ndarray]) -> None:
    try:
        os.makedirs(os.path.dirname(path), exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=os.path.dirname(path), suffix=".tmp")
        try:
            with os.fdopen(fd, "wb") as fh:
                np.savez(fh, **arrays)
            os.chmod(tmp, 0o644)  # mkstemp's 0600 would hide it from the machine's others
            os.replace(tmp, path)  # whole or not at all, even with two writers
        except BaseException:
            os.unlink(tmp)
            raise
    except OSError:  # read-only or full: the arrays are still returned
        pass


def cached(name: str, key: str, deps: tuple[str, ...], names: tuple[str, ...],
           make: Callable[[], dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    """make() (a dict of the arrays `names`), or the copy stored for (name, key, deps)."""
    path = path_of(name, key, deps)
    if path is not None and (found := _read(path, names)) is not None:
        return found
    arrays = make()
    if set(arrays) != set(names):
        raise ValueError(f"make() returned {sorted(arrays)}, expected {sorted(names)}")
    if path is not None:
        _write(path, arrays)
    return arrays
