"""Two tiny simulators for the algorithm tests (DQN, TD-search), in plain Python.

    Bandit  one state; action 1 pays 1, action 0 pays 0; every step ends the episode
    Chain   states 0 .. n in a row; every action moves one state right, with reward
            rewards[s]; state n is terminal. Deterministic.

They override the model methods of sims.base.Simulator (step_batch_uniforms, keys,
terminals; step, step_batch and the rest follow) instead of registering jitted
kernels: sims.base's batch kernels are cached for every registered constants type,
and their cache index would then name this test module, which a process without tests/
on its path cannot import. So they cannot be searched (`jit_kernels` is None).
"""

from __future__ import annotations

import numpy as np

from sims.base import Simulator


class PythonModel(Simulator):
    """A simulator whose model is `transition(state, a) -> (next, r, terminal)` and
    `terminal(state)` in Python, with the noise of Sec. 4.1 on the same uniforms."""

    def jit_kernels(self):
        return None

    def transition(self, state, a):
        raise NotImplementedError

    def terminal(self, state) -> bool:
        raise NotImplementedError

    def step_batch_uniforms(self, states, actions, u):
        states = np.asarray(states, np.int64).reshape(-1, *self.state_shape)
        actions, u, A = np.asarray(actions, np.int64), np.asarray(u, np.float64), self.n_actions
        out = (np.empty_like(states), np.empty(len(states)), np.empty(len(states), np.bool_))
        for k, s in enumerate(states):
            a = min(int(u[k, 1] * A), A - 1) if u[k, 0] < self.noise else int(actions[k])
            out[0][k], out[1][k], out[2][k] = self.transition(s, a)
        return out

    def step(self, state, action, rng):
        nxt, r, t = self.step_batch_uniforms(np.asarray(state)[None], [action],
                                             rng.random((1, 2)))
        return nxt[0], float(r[0]), bool(t[0])

    def keys(self, states):
        return np.asarray(states, np.int64).reshape(len(states), -1)[:, 0].copy()

    def terminals(self, states):
        return np.array([self.terminal(s) for s in states], np.bool_)


class Bandit(PythonModel):
    """One state; action 1 pays 1, action 0 pays 0; every step ends the episode."""

    name = "bandit"
    action_names = ("zero", "one")
    state_shape = (1,)
    obs_shape = (1, 8, 8)

    def __init__(self, noise: float = 0.0):
        self.noise = noise

    def transition(self, state, a):
        return np.ones(1, np.int64), float(a == 1), True

    def terminal(self, state) -> bool:
        return bool(state[0] == 1)

    def reset(self, rng):
        return np.zeros(1, np.int64)

    def feature_blocks(self):
        return [("state", 0, 2)]

    def observe_u8(self, state):
        return np.full(self.obs_shape, 60 + 120 * int(state[0]), np.uint8)

    def render_rgb(self, state):
        return np.repeat(self.observe_u8(state)[0][..., None], 3, axis=2)


class Chain(PythonModel):
    """States 0 .. n in a row, n = len(rewards); every action moves one state right with
    reward rewards[s]; state n is terminal. Deterministic."""

    name = "chain"
    state_shape = (1,)
    obs_shape = (1, 1, 1)
    noise = 0.0

    def __init__(self, rewards, n_actions: int = 1):
        self.rewards = tuple(rewards)
        self.action_names = tuple(f"a{k}" for k in range(n_actions))

    def transition(self, state, a):
        s, n = int(state[0]), len(self.rewards)
        if s >= n:  # the terminal state stays
            return np.array([s], np.int64), 0.0, True
        return np.array([s + 1], np.int64), self.rewards[s], s + 1 == n

    def terminal(self, state) -> bool:
        return int(state[0]) == len(self.rewards)

    def reset(self, rng):
        return np.zeros(1, np.int64)

    def feature_blocks(self):
        return [("s", 0, len(self.rewards) + 1)]

    def observe_u8(self, state):
        return np.zeros(self.obs_shape, np.uint8)

    def render_rgb(self, state):
        return np.zeros((1, 1, 3), np.uint8)
