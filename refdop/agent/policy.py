"""Policies: what every algorithm returns, and what the evaluation and roll-outs run.

A policy maps a batch of states to actions: `act(states [K, ...], rng) -> int64 [K]`.

    QPolicy        pi(s) = argmax_a Q_theta(s, a)               (DOP, Alg. 1 line 4)
    TreePolicy     the action with the best mean backed-up return in the persistent
                   search statistics of s; a seeded random action where s is unseen
                   (vanilla-UCT, random-UCT)
    RandomPolicy   uniform over actions (pi^0)

(The roll-outs' epsilon-greedy policy of Sec. 3.2 step 2c runs inside the search kernel,
refdop.search.kernel, on the same Q rows.)
"""

from __future__ import annotations

import numpy as np

from refdop.nn.images import to_float_obs
from refdop.search import tree as T


class RandomPolicy:
    """Uniform random actions."""

    def __init__(self, n_actions: int):
        self.n_actions = n_actions

    def act(self, states, rng):
        return rng.integers(0, self.n_actions, len(states)).astype(np.int64)


class QPolicy:
    """pi(s) = argmax_a Q_theta(s, a) (lowest index on ties). `net` is used, not copied.

    Q rows are cached by exact state key, because searches and roll-outs evaluate the
    same states over and over: call `forget()` whenever the network's weights change.
    A state's row is computed in the first batch that contains it, so a run gives the
    same Q bits every time (BLAS may round a row differently in another batch size).
    """

    MAX_CACHED = 200_000  # rows (125 actions: 100 MB at most); the cache restarts beyond

    def __init__(self, net, sim, observe=None):
        self.net, self.sim = net, sim
        self._observe = observe if observe is not None else sim.observe_batch_u8
        self._cache: dict[int, np.ndarray] = {}   # state key -> Q row, float64 [A]
        self._greedy: dict[int, int] = {}         # state key -> argmax of that row

    def forget(self) -> None:
        """Drop the cached Q rows (the network has changed)."""
        self._cache.clear()
        self._greedy.clear()

    def _fill(self, states, keys: list[int]) -> None:
        """Compute and cache the rows of the keys not cached yet (each key once)."""
        cache = self._cache
        todo: dict[int, int] = {}  # key -> first row with that key
        for k, key in enumerate(keys):
            if key not in cache:
                todo.setdefault(key, k)
        if not todo:
            return
        if len(cache) + len(todo) > self.MAX_CACHED:  # restart, with the whole batch to do
            self.forget()
            todo = {}
            for k, key in enumerate(keys):
                todo.setdefault(key, k)
        q = self.compute(states[list(todo.values())])
        for key, row, best in zip(todo, q, np.argmax(q, axis=1).tolist(), strict=True):
            cache[key] = row
            self._greedy[key] = best

    def compute(self, states) -> np.ndarray:
        """Q_theta(s, .) for states [K, ...] -> float64 [K, A], computed now: the rows
        are neither read from the cache nor kept (for callers with a table of their own)."""
        return np.asarray(self.net.q_values(to_float_obs(self._observe(states))), np.float64)

    def q(self, states) -> np.ndarray:
        """Q_theta(s, .) for states [K, ...] -> float64 [K, A]."""
        keys = self.sim.keys(states).tolist()
        self._fill(states, keys)
        return np.stack([self._cache[key] for key in keys])

    def act(self, states, rng=None):
        keys = self.sim.keys(states).tolist()
        self._fill(states, keys)
        return np.array([self._greedy[key] for key in keys], np.int64)


class CachedObserver:
    """sim.observe_batch_u8 with the images kept by state key (they never change, while Q
    does): planners that re-read Q every iteration render each state once per run."""

    MAX_CACHED = 100_000  # images (nav: 3 KiB each); the cache restarts beyond

    def __init__(self, sim):
        self.sim = sim
        self._images: dict[int, np.ndarray] = {}

    def __call__(self, states) -> np.ndarray:
        keys = self.sim.keys(states).tolist()
        todo = [k for k, key in enumerate(keys) if key not in self._images]
        if todo:
            if len(self._images) + len(todo) > self.MAX_CACHED:
                self._images.clear()
                todo = list(range(len(keys)))
            for k, img in zip(todo, self.sim.observe_batch_u8(states[todo]), strict=True):
                self._images.setdefault(keys[k], img)
        return np.stack([self._images[key] for key in keys])


class TreePolicy:
    """Best mean return in `search`'s statistics for the state key; random if unseen."""

    def __init__(self, search):
        self.search = search

    def act(self, states, rng):
        tr = self.search.tree
        keys = np.ascontiguousarray(self.search.sim.keys(states), np.int64)
        out = np.empty(len(keys), np.int64)
        T.greedy_actions(tr.kernel_arrays(), keys, out)
        # Draw for every state, seen or not, so that the rng stream does not depend on
        # what the tree has seen.
        fallback = rng.integers(0, tr.n_actions, len(keys))
        return np.where(out >= 0, out, fallback).astype(np.int64)
