"""The experience-replay memory D of DQN (Mnih et al. 2015, Algorithm 1 and Methods).

Mnih et al.: "we store the agent's experiences e_t = (s_t, a_t, r_t, s_{t+1}) at each
time-step in a data set D_t = {e_1, ..., e_t} [...] During learning, we apply
Q-learning updates, on samples (or minibatches) of experience (s, a, r, s') ~ U(D),
drawn uniformly at random from the pool of stored samples." and "the replay memory
only stores the last N experience tuples".

So, unlike DOP's D^{0:i} (refdop.agent.dataset, which only grows), D is a ring of N slots:
transition number t (counting from 0) goes to slot t mod N, overwriting the oldest
one once the ring is full. A mini-batch is B slot indices drawn uniformly, with
replacement, from a seeded Generator.
"""

from __future__ import annotations

import numpy as np

from refdop.checks import positive_int
from refdop.errors import RefdopError
from refdop.nn.batch import Batch
from refdop.nn.images import to_float_obs


class ReplayBuffer:
    """D: the last `capacity` transitions (s, a, r, s', terminal), as uint8 images.

    Parameters
    ----------
    capacity : N >= 1, the number of transitions kept.
    obs_shape : (C, H, W) of the uint8 observations (Simulator.observe_u8).

    Storage, n = len(self) <= N, in slot order (slot t mod N holds transition t):
        obs_u8 (n, C, H, W) uint8          image of s_t
        actions (n,) int64                 a_t
        rewards (n,) float64               r_{t+1}
        next_obs_u8 (n, C, H, W) uint8     image of s_{t+1}
        terminals (n,) bool                s_{t+1} is terminal

    Attributes
    ----------
    added : transitions added so far (those overwritten included).
    """

    def __init__(self, capacity: int, obs_shape: tuple[int, int, int]):
        self.capacity = positive_int("capacity", capacity)
        if (not isinstance(obs_shape, (tuple, list)) or len(obs_shape) != 3
                or any(not isinstance(d, (int, np.integer)) or d < 1 for d in obs_shape)):
            raise RefdopError(f"obs_shape must be (C, H, W) of positive integers, "
                              f"got {obs_shape!r}")
        self.obs_shape = tuple(int(d) for d in obs_shape)
        N = self.capacity
        self._obs = np.zeros((N, *self.obs_shape), np.uint8)
        self._next_obs = np.zeros((N, *self.obs_shape), np.uint8)
        self._actions = np.zeros(N, np.int64)
        self._rewards = np.zeros(N, np.float64)
        self._terminals = np.zeros(N, bool)
        self.added = 0

    def __len__(self) -> int:
        return min(self.added, self.capacity)

    def _view(self, a: np.ndarray) -> np.ndarray:
        v = a[:len(self)]
        v.flags.writeable = False
        return v

    obs_u8 = property(lambda self: self._view(self._obs), doc="image of s_t, (n, C, H, W)")
    actions = property(lambda self: self._view(self._actions), doc="a_t, int64 (n,)")
    rewards = property(lambda self: self._view(self._rewards), doc="r_{t+1}, float64 (n,)")
    next_obs_u8 = property(lambda self: self._view(self._next_obs), doc="image of s_{t+1}")
    terminals = property(lambda self: self._view(self._terminals), doc="s_{t+1} terminal")

    def add(self, obs_u8: np.ndarray, action: int, reward: float, next_obs_u8: np.ndarray,
            terminal: bool) -> int:
        """Store e_t in slot t mod N (the oldest transition goes once D is full); the slot.

        obs_u8, next_obs_u8 : uint8 (C, H, W); action : int in [0, A); reward : finite.
        """
        for name, img in (("obs_u8", obs_u8), ("next_obs_u8", next_obs_u8)):
            if img.shape != self.obs_shape or img.dtype != np.uint8:
                raise RefdopError(f"ReplayBuffer.add: {name} must be uint8 {self.obs_shape}, "
                                  f"got {img.dtype} {img.shape}")
        slot = self.added % self.capacity
        self._obs[slot] = obs_u8
        self._next_obs[slot] = next_obs_u8
        self._actions[slot] = action
        self._rewards[slot] = reward
        self._terminals[slot] = terminal
        self.added += 1
        return slot

    def indices(self, batch_size: int, rng: np.random.Generator) -> np.ndarray:
        """B slots ~ U{0, ..., n-1}, with replacement: int64 (B,)."""
        positive_int("batch_size", batch_size)
        if len(self) == 0:
            raise RefdopError("ReplayBuffer.sample: the buffer is empty; add transitions first")
        return rng.integers(0, len(self), batch_size).astype(np.int64)

    def sample(self, batch_size: int, rng: np.random.Generator) -> Batch:
        """A mini-batch (s, a, r, s') ~ U(D) of B transitions, images as float32 in [0, 1]."""
        idx = self.indices(batch_size, rng)
        return Batch(obs=to_float_obs(self._obs[idx]), actions=self._actions[idx],
                     rewards=self._rewards[idx], next_obs=to_float_obs(self._next_obs[idx]),
                     terminals=self._terminals[idx])
