"""Explored-state accounting: the x-axis of the paper's figures (Sec. 4.2-4.4).

`ExploredStates` is a set of state keys with per-iteration counts. The search keeps
two (refdop.search.Search): `explored`, the states it expanded or executed (the
paper's x-axis), and `generated`, which adds the roll-out states. Identity is a
state key: the simulator's exact key, or the image comparison operator of Sec. 3.2
(`ImageKeyer`).
"""

from __future__ import annotations

import numpy as np

from refdop.errors import RefdopError


class ExploredStates:
    """The set of distinct state keys generated so far, with per-iteration counts."""

    def __init__(self) -> None:
        self._seen: set[int] = set()
        self.new_this_iteration = 0

    def add(self, keys: np.ndarray) -> int:
        """Record keys int64 [K]; return how many were new."""
        before = len(self._seen)
        self._seen.update(np.asarray(keys, np.int64).tolist())
        new = len(self._seen) - before
        self.new_this_iteration += new
        return new

    def start_iteration(self) -> None:
        self.new_this_iteration = 0

    @property
    def total(self) -> int:
        return len(self._seen)

    def __contains__(self, key: int) -> bool:
        return int(key) in self._seen


class ImageKeyer:
    """The comparison operator of Sec. 3.2: two states are the same when their images
    differ by less than xi.

        same(s, s')  <=>  max_pixel |o(s) - o(s')| < xi      (o = observe, in [0, 1])

    `keys(states)` returns, per state, the id of the first stored representative
    image that is the same (ids count up from 0 in order of first sight), storing
    the image as a new representative when there is none. On the grid simulators,
    distinct states differ by at least one grey level step in some pixel, so with xi
    below that step this agrees with the exact key (tests/test_explored.py).
    """

    def __init__(self, observe_u8, xi: float):
        if not 0.0 < xi <= 1.0:
            raise RefdopError(f"xi must be a number in (0, 1], got {xi!r}")
        self._observe_u8 = observe_u8
        self._limit = xi * 255.0  # same iff max |diff| (uint8 units) < limit
        self._exact: dict[bytes, int] = {}
        self._reps = np.empty((0, 0), np.int16)  # [capacity, pixels], first _n rows used
        self._n = 0

    def key_of_image(self, img_u8: np.ndarray, add: bool = True) -> int:
        """The id of the first representative within xi; a new one (add) or -1 (not add)."""
        b = img_u8.tobytes()
        hit = self._exact.get(b)
        if hit is not None:
            return hit
        flat = img_u8.reshape(-1).astype(np.int16)
        if self._n:
            d = np.abs(self._reps[: self._n] - flat).max(axis=1)
            close = np.flatnonzero(d < self._limit)
            if close.size:
                self._exact[b] = int(close[0])
                return int(close[0])
        if not add:
            return -1
        if self._n == len(self._reps):  # grow by doubling, keeping every representative
            grown = np.empty((max(64, 2 * self._n), flat.size), np.int16)
            if self._n:
                grown[: self._n] = self._reps[: self._n]
            self._reps = grown
        self._reps[self._n] = flat
        self._n += 1
        self._exact[b] = self._n - 1
        return self._n - 1

    def keys(self, states: np.ndarray) -> np.ndarray:
        """Ids of states [K, ...] -> int64 [K]; unseen images become new representatives."""
        return np.array([self.key_of_image(self._observe_u8(s)) for s in states], np.int64)

    def lookup(self, states: np.ndarray) -> np.ndarray:
        """As keys, but read-only: -1 for an image that matches no representative."""
        return np.array([self.key_of_image(self._observe_u8(s), add=False) for s in states],
                        np.int64)

    def __len__(self) -> int:
        return self._n
