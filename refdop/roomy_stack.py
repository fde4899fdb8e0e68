"""Call a function from a frame that leaves the frames above it a megabyte of room.

CPython (3.11 and later) keeps Python frames in chunks of 16 KiB or more, allocated with
mmap, and unmaps a chunk as soon as the stack returns below its first frame. Numba's
compiler recurses deeply, and up and down across such a boundary many times per kernel:
each crossing is one mmap and one munmap, plus the page faults of a fresh chunk, and a
first compile of the network makes hundreds of thousands of them
(benchmarks/bench_compile_stack.py counts them and times the difference).

`call(f, *args)` runs f from a trampoline whose code object claims a 1 MiB value stack.
Its frame therefore gets a 2 MiB chunk of its own, and the frames f pushes fill the
other half of that chunk instead of crossing into chunks of their own. The claimed
slots are never touched (a frame initialises its locals, not its value stack), so the
cost is one 2 MiB mapping per call. Nothing computed changes: this moves frames in
memory, never what they do.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, TypeVar

T = TypeVar("T")

#: value-stack slots the trampoline claims: 1 MiB of 8-byte slots, so that its chunk is
#: 2 MiB (the next power of two) with about 1 MiB free above the trampoline's frame
ROOM_SLOTS = (1 << 20) // 8


def _trampoline(f, args, kwargs):
    return f(*args, **kwargs)


_trampoline.__code__ = _trampoline.__code__.replace(
    co_stacksize=_trampoline.__code__.co_stacksize + ROOM_SLOTS)


def call(f: Callable[..., T], *args: Any, **kwargs: Any) -> T:
    """f(*args, **kwargs), its frames inside one roomy chunk (module docstring)."""
    return _trampoline(f, args, kwargs)
