"""Q rows by state key, for the search kernel: a growing table filled on demand.

The kernel (refdop.search.kernel) cannot run the network, so it reads Q(s, .) from a
table keyed by the simulator's state key and reports the states whose rows are
missing; `QRows.fill` computes them with the learner's q_fn and adds them. The hash is
the tree's (refdop.search.tree: open addressing, power-of-two size, load <= 1/2).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from numba import njit

from refdop.search.kernel import QTable
from refdop.search.tree import _tt_put, tt_find


@njit(cache=True)
def table_insert(tt_keys, tt_rows, keys, first_row):
    """Insert keys [K] with rows first_row .. first_row + K - 1 (the caller keeps load <= 1/2)."""
    for i in range(keys.shape[0]):
        _tt_put(tt_keys, tt_rows, keys[i], first_row + i)


@njit(cache=True)
def table_find(tt_keys, tt_rows, keys, out):
    """The row of every key int64 [K] into out int64 [K] (-1: absent)."""
    for i in range(keys.shape[0]):
        out[i] = tt_find(tt_keys, tt_rows, keys[i])


class QRows:
    """Q(s, .) rows by state key, computed by `q_fn(states [K, S]) -> float [K, A]` the
    first time the search misses them, and kept while q_fn's Q does not change.

    values float64 [capacity, A] holds the rows, best int64 [capacity] their argmax
    (lowest index on ties, as np.argmax); rows 0 .. n-1 are in use. A row is computed in
    the batch of the search's misses that first holds its state, so a run gives the
    same bits every time.
    """

    def __init__(self, q_fn: Callable[[np.ndarray], np.ndarray], n_actions: int, sim,
                 capacity: int = 1024):
        self.q_fn, self.sim, self.n = q_fn, sim, 0
        self.values = np.zeros((capacity, n_actions))
        self.best = np.zeros(capacity, np.int64)
        self._keys = np.zeros(capacity, np.int64)  # rows 0 .. n-1: each row's key
        self._index(2 * capacity)

    def _index(self, size: int) -> None:
        size = 1 << max(4, int(size - 1).bit_length())
        self.tt_keys = np.full(size, -1, np.int64)
        self.tt_rows = np.full(size, -1, np.int64)
        table_insert(self.tt_keys, self.tt_rows, self._keys[:self.n], 0)

    def table(self) -> QTable:
        return QTable(self.tt_keys, self.tt_rows, self.values, self.best)

    def find(self, keys: np.ndarray) -> np.ndarray:
        keys = np.ascontiguousarray(keys, np.int64)
        out = np.empty(len(keys), np.int64)
        table_find(self.tt_keys, self.tt_rows, keys, out)
        return out

    def fill(self, states: np.ndarray) -> int:
        """Compute and add the rows of the states not in the table yet (each new key
        once, in order of first appearance); returns how many were added."""
        keys = self.sim.keys(states)
        _, first = np.unique(keys, return_index=True)
        first.sort()
        new = first[self.find(keys[first]) < 0]
        if new.size:
            self.add(keys[new], np.asarray(self.q_fn(states[new]), np.float64))
        return int(new.size)

    def add(self, keys: np.ndarray, values: np.ndarray) -> None:
        """Add new keys [K] (not present yet) with their rows values [K, A]."""
        keys = np.ascontiguousarray(keys, np.int64)
        first, need = self.n, self.n + len(keys)
        if need > len(self.values):
            cap = len(self.values)
            while cap < need:
                cap *= 2
            grow = cap - len(self.values)
            self.values = np.concatenate([self.values, np.zeros((grow, self.values.shape[1]))])
            self.best = np.concatenate([self.best, np.zeros(grow, np.int64)])
            self._keys = np.concatenate([self._keys, np.zeros(grow, np.int64)])
        self.values[first:need] = values
        self.best[first:need] = np.argmax(values, axis=1)
        self._keys[first:need] = keys
        self.n = need
        if 2 * need > len(self.tt_keys):
            self._index(4 * need)
        else:
            table_insert(self.tt_keys, self.tt_rows, keys, first)


def empty_table(n_actions: int) -> QTable:
    """A table with no rows, for rules and roll-outs that read no Q."""
    return QTable(np.full(16, -1, np.int64), np.full(16, -1, np.int64),
                  np.zeros((1, n_actions)), np.zeros(1, np.int64))
