"""D^{0:i}, the aggregated dataset of transitions (Sec. 3.1; Algorithm 1, line 3).

Sec. 3.1: "at each iteration i of DOP we collect a dataset D^i = {x} of transitions
experienced by the agent, and we aggregate it into D^{0:i} = {U D^d | d = 0 ... i}
[...] the network is always re-trained using mini-batches of samples randomly
selected within D^{0:i}, until the dataset is exhaustively used."
Algorithm 1, line 3: D^{0:i} <- D^i U D^{0:i-1}.

A transition is x = (s_t, a_t, s_{t+1}, r_{t+1}) (Sec. 3.1) plus the flag "s_{t+1} is
terminal", which the TD target needs (Eq. 1; qnet.py). Nothing is ever dropped: unlike
a replay buffer, D^{0:i} only grows. The union keeps duplicates (the same transition
seen twice is stored twice, so it weighs twice in the loss, as a multiset union).
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np

from refdop.checks import positive_int
from refdop.errors import RefdopError
from refdop.nn.batch import Batch
from refdop.nn.images import to_float_obs


class Dataset:
    """D^{0:i}: every transition collected so far, in preallocated arrays that double when full.

    Parameters
    ----------
    obs_shape : (C, H, W) of the uint8 observations.
    state_shape, state_dtype : shape and dtype of one simulator state (kept for
        provenance and tests; the network reads only the images).
    capacity : initial number of transitions the arrays hold (>= 1).

    Storage, N = len(self) (read-only trimmed views, in insertion order):
        states (N, *state_shape) state_dtype     s_t
        obs_u8 (N, C, H, W) uint8                Simulator.observe_u8(s_t)
        actions (N,) int64                       a_t
        rewards (N,) float64                     r_{t+1}
        next_states (N, *state_shape)            s_{t+1}
        next_obs_u8 (N, C, H, W) uint8           Simulator.observe_u8(s_{t+1})
        terminals (N,) bool                      s_{t+1} is terminal

    `memory_per_transition()` with 1x32x32 images and int64 [6] states is
    1024 + 1024 (two images) + 48 + 48 (two states) + 8 + 8 + 1 = 2,161 bytes; with
    nav's RGB 3x32x32 images it is 3072 + 3072 + 113 = 6,257 bytes. The arrays hold up
    to twice len(self) transitions after a doubling.
    """

    def __init__(self, obs_shape: tuple[int, ...], state_shape: tuple[int, ...], state_dtype,
                 capacity: int = 256):
        if (not isinstance(obs_shape, (tuple, list)) or len(obs_shape) != 3
                or any(not isinstance(d, (int, np.integer)) or d < 1 for d in obs_shape)):
            raise RefdopError(f"obs_shape must be (C, H, W) of positive integers, "
                              f"got {obs_shape!r}")
        if not isinstance(state_shape, (tuple, list)) or any(
                not isinstance(d, (int, np.integer)) or d < 0 for d in state_shape):
            raise RefdopError(f"state_shape must be a tuple of non-negative integers, "
                              f"got {state_shape!r}")
        positive_int("capacity", capacity)
        self.obs_shape = tuple(int(d) for d in obs_shape)
        self.state_shape = tuple(int(d) for d in state_shape)
        try:
            self.state_dtype = np.dtype(state_dtype)
        except TypeError:
            raise RefdopError(f"state_dtype must be a numpy dtype, got {state_dtype!r}") from None
        self._n = 0
        self._arrays = self._allocate(int(capacity))

    def _allocate(self, cap: int) -> dict[str, np.ndarray]:
        return {
            "states": np.empty((cap, *self.state_shape), self.state_dtype),
            "obs_u8": np.empty((cap, *self.obs_shape), np.uint8),
            "actions": np.empty(cap, np.int64),
            "rewards": np.empty(cap, np.float64),
            "next_states": np.empty((cap, *self.state_shape), self.state_dtype),
            "next_obs_u8": np.empty((cap, *self.obs_shape), np.uint8),
            "terminals": np.empty(cap, bool),
        }

    @property
    def capacity(self) -> int:
        return len(self._arrays["actions"])

    def __len__(self) -> int:
        return self._n

    def _view(self, name: str) -> np.ndarray:
        v = self._arrays[name][:self._n]
        v.flags.writeable = False
        return v

    states = property(lambda self: self._view("states"), doc="s_t, (N, *state_shape)")
    obs_u8 = property(lambda self: self._view("obs_u8"), doc="image of s_t, uint8 (N, C, H, W)")
    actions = property(lambda self: self._view("actions"), doc="a_t, int64 (N,)")
    rewards = property(lambda self: self._view("rewards"), doc="r_{t+1}, float64 (N,)")
    next_states = property(lambda self: self._view("next_states"), doc="s_{t+1}")
    next_obs_u8 = property(lambda self: self._view("next_obs_u8"), doc="image of s_{t+1}")
    terminals = property(lambda self: self._view("terminals"), doc="s_{t+1} terminal, bool (N,)")

    def memory_per_transition(self) -> int:
        """Bytes one stored transition takes in the arrays (see the class docstring)."""
        return sum(a[0].nbytes if a.ndim > 1 else a.itemsize for a in self._arrays.values())

    def _checked(self, name: str, a, shape: tuple[int, ...], dtype: np.dtype) -> np.ndarray:
        """`a` as `dtype` with shape `shape`, or a one-line RefdopError naming `name`."""
        a = np.asarray(a)
        if a.shape != shape:
            raise RefdopError(f"add_batch: {name} must have shape {shape}, got {a.shape}")
        if dtype == np.dtype(np.uint8) and a.dtype != np.dtype(np.uint8):
            raise RefdopError(f"add_batch: {name} must be uint8 images (observe_u8), "
                              f"got dtype {a.dtype}")
        if dtype == np.dtype(bool) and a.dtype != np.dtype(bool):
            if a.size and not (np.issubdtype(a.dtype, np.integer) and np.isin(a, (0, 1)).all()):
                raise RefdopError(f"add_batch: {name} must be bool (or 0/1), got {a.dtype}")
        elif not np.can_cast(a.dtype, dtype, "same_kind") and a.size:
            raise RefdopError(f"add_batch: {name} must be castable to {dtype}, got {a.dtype}")
        return a.astype(dtype, copy=False)

    def add_batch(self, states, obs_u8, actions, rewards, next_states, next_obs_u8,
                  terminals) -> None:
        """D^{0:i} <- D^i U D^{0:i-1} (Alg. 1 line 3): append K transitions (K may be 0).

        Parameters
        ----------
        states, next_states : (K, *state_shape), castable to state_dtype
        obs_u8, next_obs_u8 : uint8 (K, C, H, W)
        actions : integer (K,), >= 0
        rewards : real (K,), finite
        terminals : bool or 0/1 (K,)
        """
        K = len(np.asarray(actions).reshape(-1))
        if np.asarray(actions).ndim != 1:
            raise RefdopError(f"add_batch: actions must have shape (K,), "
                              f"got {np.asarray(actions).shape}")
        st, ob = (K, *self.state_shape), (K, *self.obs_shape)
        new = {
            "states": self._checked("states", states, st, self.state_dtype),
            "obs_u8": self._checked("obs_u8", obs_u8, ob, np.dtype(np.uint8)),
            "actions": self._checked("actions", actions, (K,), np.dtype(np.int64)),
            "rewards": self._checked("rewards", rewards, (K,), np.dtype(np.float64)),
            "next_states": self._checked("next_states", next_states, st, self.state_dtype),
            "next_obs_u8": self._checked("next_obs_u8", next_obs_u8, ob, np.dtype(np.uint8)),
            "terminals": self._checked("terminals", terminals, (K,), np.dtype(bool)),
        }
        if K and new["actions"].min() < 0:
            raise RefdopError(f"add_batch: actions must be >= 0, got {new['actions'].min()}")
        if K and not np.isfinite(new["rewards"]).all():
            raise RefdopError("add_batch: rewards must be finite, got nan or inf")
        if self._n + K > self.capacity:
            cap = self.capacity
            while cap < self._n + K:
                cap *= 2
            grown = self._allocate(cap)
            for name, a in self._arrays.items():
                grown[name][:self._n] = a[:self._n]
            self._arrays = grown
        for name, a in new.items():
            self._arrays[name][self._n:self._n + K] = a
        self._n += K

    def _batch(self, idx: np.ndarray | slice) -> Batch:
        a = self._arrays
        return Batch(obs=to_float_obs(a["obs_u8"][idx]), actions=a["actions"][idx].copy(),
                     rewards=a["rewards"][idx].copy(), next_obs=to_float_obs(a["next_obs_u8"][idx]),
                     terminals=a["terminals"][idx].copy())

    def all(self) -> Batch:
        """Every transition, in insertion order, as one Batch."""
        return self._batch(slice(0, self._n))

    def batches(self, batch_size: int, rng: np.random.Generator, passes: int = 1
                ) -> Iterator[Batch]:
        """Mini-batches "randomly selected within D^{0:i}, until the dataset is exhaustively
        used" (Sec. 3.1).

        Each pass draws one permutation of all N transitions from `rng` and cuts it into
        ceil(N / batch_size) mini-batches, the last one smaller when batch_size does
        not divide N. So every pass uses each transition exactly once.

        Parameters
        ----------
        batch_size : >= 1
        rng : numpy Generator (the run's minibatch stream)
        passes : >= 1

        Yields
        ------
        Batch, with B = batch_size (or fewer, for the last of a pass)
        """
        positive_int("batch_size", batch_size)
        positive_int("passes", passes)
        if not isinstance(rng, np.random.Generator):
            raise RefdopError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
        n = self._n  # a snapshot: transitions added while iterating wait for the next call
        for _ in range(passes):
            for idx in minibatch_indices(rng.permutation(n), batch_size):
                yield self._batch(idx)

    def batch(self, idx) -> Batch:
        """The transitions at rows idx int (B,), in that order, as one Batch."""
        idx = np.asarray(idx, np.int64)
        if idx.ndim != 1 or (idx.size and (idx.min() < 0 or idx.max() >= self._n)):
            raise RefdopError(f"batch: idx must be rows in [0, {self._n - 1}], got {idx!r}")
        return self._batch(idx)


def minibatch_indices(order: np.ndarray, batch_size: int) -> list[np.ndarray]:
    """One pass of `Dataset.batches` with its permutation as an input: `order` (N,), a
    permutation of the rows, cut into ceil(N / batch_size) consecutive pieces, the last
    one shorter when batch_size does not divide N."""
    return [order[start:start + batch_size] for start in range(0, len(order), batch_size)]
