"""The simulator interface that every task and every algorithm in refdop uses.

A simulator is a *model*, not an environment with hidden state: the state is a
small NumPy array owned by the caller, so a search can copy it and branch from
any state as often as it likes. All randomness comes from the Generator the
caller passes in.

Subclasses implement `reset`, `step`, `observe_u8`, `key` and `render_rgb`.
The batched methods have loop defaults; a simulator overrides them when it can
do better (nav steps a whole batch inside one Numba call).
"""

from __future__ import annotations

from abc import ABC, abstractmethod

import numpy as np


class Simulator(ABC):
    """Base class of the refdop simulators.

    Attributes:
        name: the task name used by the CLI ('nav', 'fetch', 'handover').
        action_names: one name per discrete action; the action index is the position.
        state_shape, state_dtype: the shape and dtype of every state array.
        obs_shape: (C, H, W) of `observe`, the Q-network input.
        noise: probability that an action's outcome is randomised (Sec. 4.1).
    """

    name: str
    action_names: tuple[str, ...]
    state_shape: tuple[int, ...]
    state_dtype: np.dtype
    obs_shape: tuple[int, int, int]
    noise: float

    @property
    def n_actions(self) -> int:
        return len(self.action_names)

    # --- the model ------------------------------------------------------------------------
    @abstractmethod
    def reset(self, rng: np.random.Generator) -> np.ndarray:
        """Draw a start state s_0 from the task's distribution Delta."""

    @abstractmethod
    def step(self, state: np.ndarray, action: int,
             rng: np.random.Generator) -> tuple[np.ndarray, float, bool]:
        """One transition: (s', r(s, a, s') in [0, 1], terminal). `state` is not modified."""

    def step_batch(self, states: np.ndarray, actions: np.ndarray,
                   rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """`step` over a batch: states [K, *state_shape], actions [K] ->
        (next_states [K, *state_shape], rewards [K] float64, terminals [K] bool)."""
        out = [self.step(s, int(a), rng) for s, a in zip(states, actions, strict=True)]
        nxt = np.stack([o[0] for o in out]) if out else np.empty((0, *self.state_shape),
                                                                   self.state_dtype)
        return (nxt, np.array([o[1] for o in out], np.float64),
                np.array([o[2] for o in out], bool))

    @abstractmethod
    def is_terminal(self, state: np.ndarray) -> bool:
        """True when `state` ends the episode (the task is solved)."""

    # --- the state space ------------------------------------------------------------------
    def all_states(self) -> np.ndarray | None:
        """Every state the simulator can be in, int64 [n, *state_shape] (the exact solver
        enumerates them), or None when the state space is too large to enumerate."""
        return None

    def start_states(self) -> np.ndarray | None:
        """The support of Delta, int64 [n, *state_shape]: `reset` draws one of these rows
        uniformly. None when it is too large to enumerate."""
        return None

    # --- identity -------------------------------------------------------------------------
    @abstractmethod
    def key(self, state: np.ndarray) -> int:
        """The discretised identity of a state, a non-negative int64, used to count explored
        states and to share search statistics between equal states."""

    def keys(self, states: np.ndarray) -> np.ndarray:
        """`key` over a batch: states [K, *state_shape] -> int64 [K]."""
        return np.array([self.key(s) for s in states], np.int64)

    # --- pictures -------------------------------------------------------------------------
    @abstractmethod
    def observe_u8(self, state: np.ndarray) -> np.ndarray:
        """The observation as uint8 [C, H, W], drawn with Pillow."""

    def observe(self, state: np.ndarray) -> np.ndarray:
        """The Q-network input: float32 [C, H, W] in [0, 1], exactly observe_u8 / 255."""
        return to_float_obs(self.observe_u8(state))

    def observe_batch_u8(self, states: np.ndarray) -> np.ndarray:
        """`observe_u8` over a batch: [K, *state_shape] -> uint8 [K, C, H, W]."""
        out = np.empty((len(states), *self.obs_shape), np.uint8)
        for i, s in enumerate(states):
            out[i] = self.observe_u8(s)
        return out

    @abstractmethod
    def render_rgb(self, state: np.ndarray) -> np.ndarray:
        """A larger colour frame for people: uint8 [H, W, 3]."""


def batch_buffers(states, actions, rng: np.random.Generator, n_uniforms: int = 2):
    """The arguments of a jitted batch step: contiguous int64 states [K, n] and actions [K],
    the K x n_uniforms noise uniforms drawn from `rng`, and the output buffers
    (next states like `states`, rewards float64 [K], terminals bool [K])."""
    states = np.ascontiguousarray(states, np.int64)
    actions = np.ascontiguousarray(actions, np.int64)
    k = states.shape[0]
    return (states, actions, rng.random((k, n_uniforms)), np.empty_like(states),
            np.empty(k, np.float64), np.empty(k, np.bool_))


def to_float_obs(obs_u8: np.ndarray) -> np.ndarray:
    """uint8 observations -> float32 in [0, 1], bit-identical to Simulator.observe."""
    return obs_u8.astype(np.float32) / np.float32(255.0)
