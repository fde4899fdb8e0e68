"""A Gymnasium environment around any `sims.base.Simulator`.

The simulators are models: the caller owns the state and the Generator. `SimEnv`
turns one into an ordinary environment that owns both, for code written against
Gymnasium (wrappers, `check_env`, recorders).

    env = SimEnv(sims.make("fetch"), max_steps=50, render_mode="rgb_array")
    obs, info = env.reset(seed=0)
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample())

- observation: `sim.observe_u8(state)`, uint8 `[C, H, W]` (Box(0, 255)), the picture the
  Q-network reads (refdop scales it to [0, 1] itself).
- terminated: the simulator's terminal flag; truncated: `max_steps` steps were taken
  without termination (never when max_steps is None).
- info: `{"state": a copy of the state, "key": sim.key(state)}`.
- randomness: `reset(seed=s)` seeds `self.np_random`, the one Generator that drives
  both `sim.reset` and every `sim.step`, so a seed fixes the whole episode.
- `reset(options={"state": s})` starts from a given state instead of drawing one.

Registered ids (`import sims` registers them; `sims.GYM_IDS`):

    env = gymnasium.make("refdop/Nav-v0")   # also refdop/Fetch-v0, refdop/Handover-v0

builds `make_env(task)`: the simulator with its defaults (noise 0.05, its image size)
and no step limit of its own, wrapped by Gymnasium's TimeLimit at
`max_episode_steps` = 100 (override with `gymnasium.make(id, max_episode_steps=n)`).
Keyword arguments of `gymnasium.make` reach `make_env`: `noise`, `render_mode` and the
simulator's own arguments (e.g. `obs_size`).
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from sims.base import Simulator
from sims.errors import SimulatorError


class SimEnv(gym.Env):
    """A `Simulator` as a `gymnasium.Env` (module docstring)."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 4}

    def __init__(self, sim: Simulator, max_steps: int | None = 100,
                 render_mode: str | None = None):
        if max_steps is not None and max_steps < 1:
            raise SimulatorError(f"max_steps must be an integer >= 1 or None, got {max_steps!r}")
        if render_mode not in (None, "rgb_array"):
            raise SimulatorError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.sim = sim
        self.max_steps = None if max_steps is None else int(max_steps)
        self.render_mode = render_mode
        self.action_space = gym.spaces.Discrete(sim.n_actions)
        self.observation_space = gym.spaces.Box(0, 255, sim.obs_shape, np.uint8)
        self.state: np.ndarray | None = None
        self.t = 0

    def _obs(self) -> np.ndarray:
        return self.sim.observe_u8(self.state)

    def _info(self) -> dict[str, Any]:
        return {"state": self.state.copy(), "key": self.sim.key(self.state)}

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        if options and "state" in options:
            state = np.array(options["state"], self.sim.state_dtype)
            if state.shape != self.sim.state_shape:
                raise SimulatorError(f"options['state'] must have shape {self.sim.state_shape}, "
                                 f"got {state.shape}")
            self.state = state
        else:
            self.state = self.sim.reset(self.np_random)
        self.t = 0
        return self._obs(), self._info()

    def step(self, action):
        if self.state is None:
            raise RuntimeError("call reset() before step()")
        if not self.action_space.contains(action):
            raise SimulatorError(f"action must be an integer in [0, {self.sim.n_actions}), "
                             f"got {action!r}")
        self.state, reward, terminated = self.sim.step(self.state, int(action), self.np_random)
        self.t += 1
        truncated = self.max_steps is not None and self.t >= self.max_steps and not terminated
        return self._obs(), float(reward), bool(terminated), bool(truncated), self._info()

    def render(self):
        if self.render_mode == "rgb_array" and self.state is not None:
            return self.sim.render_rgb(self.state)
        return None


def make_env(task: str, noise: float = 0.05, render_mode: str | None = None,
             **sim_kwargs) -> SimEnv:
    """The entry point of the registered ids: `SimEnv(sims.make(task, ...))` without a
    step limit of its own (the registration's TimeLimit truncates)."""
    import sims

    return SimEnv(sims.make(task, noise=noise, **sim_kwargs), max_steps=None,
                  render_mode=render_mode)
