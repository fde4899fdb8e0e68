"""Drop a module's Numba cache when a file its cached kernels inline has changed.

Numba keys a cached kernel on its own source file only. A kernel that calls kernels of
other files (the batch step of sims.base calls each simulator's step; the search
kernel calls them too) would keep running their old code after they change.
`drop_stale(module_file, deps)` stores a digest of the dependency files beside the
cache and deletes the module's cache files when it differs.
"""

from __future__ import annotations

import glob
import hashlib
import os

#: the directory that holds the `sims` and `refdop` packages (the repository, or
#: site-packages for an installed copy)
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def digest(patterns) -> str:
    """sha256 (hex) of the files matching the glob patterns (from ROOT): names and bytes."""
    h = hashlib.sha256()
    for pattern in patterns:
        for path in sorted(glob.glob(os.path.join(ROOT, pattern))):
            h.update(os.path.relpath(path, ROOT).encode())
            with open(path, "rb") as fh:
                h.update(fh.read())
    return h.hexdigest()


def drop_stale(module_file: str, deps: tuple[str, ...]) -> None:
    """Delete `module_file`'s .nbi/.nbc cache files if the files matching `deps` (glob
    patterns from ROOT, e.g. 'sims/*.py') changed since the digest stored last time;
    then store the new digest."""
    if os.environ.get("NUMBA_DISABLE_JIT") == "1":
        return
    cache_dir = os.environ.get("NUMBA_CACHE_DIR") or os.path.join(
        os.path.dirname(module_file), "__pycache__")
    stem = os.path.splitext(os.path.basename(module_file))[0]
    stamp = os.path.join(cache_dir, f"{stem}.deps-digest")
    try:
        digest_now = digest(deps)
    except OSError:  # a dependency cannot be read: nothing to compare against
        return
    try:
        with open(stamp, encoding="utf-8") as fh:
            if fh.read() == digest_now:
                return
    except OSError:
        pass
    try:
        for f in glob.glob(os.path.join(cache_dir, "**", f"{stem}.*.nb[ic]"), recursive=True):
            os.remove(f)
        os.makedirs(cache_dir, exist_ok=True)
        with open(stamp, "w", encoding="utf-8") as fh:
            fh.write(digest_now)
    except OSError:  # a read-only install: Numba then caches nowhere either
        pass
