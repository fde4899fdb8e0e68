"""The simulator interface that every task and every algorithm in refdop uses.

A simulator is a *model*, not an environment with hidden state: the state is a small
int64 array owned by the caller, so a search can copy it and branch from any state
as often as it likes. All randomness comes from the Generator the caller passes in,
or, inside Numba code, from uniforms drawn from one.

The model is three jitted kernels per simulator. Each is reached through one generic
entry point below, so that every caller (the simulator's own methods, the search
kernel of refdop.search, the exact solver) runs the very same code:

    sim_step(consts, state, a, u0, u1, out) -> (r, terminal)   one transition into out
    sim_key(consts, state) -> int64                            the state's identity
    sim_terminal(consts, state) -> bool                        the state ends the episode

`consts` is what `Simulator.jit_kernels()` returns: a NamedTuple of the simulator's
constants, whose class names its kernels (`register_kernels`). Jitted code resolves
the entry points at compile time from that class (a Numba overload per class), so a
call carries no other simulator's constants; plain Python, and NUMBA_DISABLE_JIT=1,
looks the kernels up by the class at run time.

The noise of Sec. 4.1, the same for every simulator: the executed action is a, or
the uniformly random min(floor(u1 * A), A - 1) when u0 < noise. `step` and
`step_batch` draw (u0, u1) from their Generator as rng.random(2) per transition.

Subclasses implement `jit_kernels`, `reset`, `observe_u8` and `render_rgb`; the rest
has one implementation here, on the kernels.
"""

from __future__ import annotations

from abc import ABC, abstractmethod

import numpy as np
from numba import njit, types
from numba.extending import overload

from sims import cache_guard
from sims.errors import SimulatorError

# The batch kernels below inline every simulator's kernels: drop their cache when any
# simulator's source changes.
cache_guard.drop_stale(__file__, ("sims/*.py",))

#: consts class -> (step, key, terminal) kernels, for plain-Python dispatch
_KERNELS: dict[type, tuple] = {}


def sim_step(consts, state, a, u0, u1, out):
    """One transition of int64 state [S] under action a, with the noise uniforms u0, u1
    (module docstring), written into out int64 [S]. Returns (r float64, terminal)."""
    return _KERNELS[type(consts)][0](consts, state, a, u0, u1, out)


def sim_key(consts, state):
    """The identity of a state: a non-negative int64, unique per state."""
    return _KERNELS[type(consts)][1](consts, state)


def sim_terminal(consts, state):
    """Whether the state ends the episode (the task is solved)."""
    return _KERNELS[type(consts)][2](consts, state)


def register_kernels(consts_type: type, step, key, terminal) -> None:
    """Make `step`, `key` and `terminal` (jitted functions with the signatures of
    sim_step, sim_key, sim_terminal, parameter names included) the kernels of every
    `consts_type` instance."""
    _KERNELS[consts_type] = (step, key, terminal)

    def mine(consts) -> bool:
        return isinstance(consts, types.BaseNamedTuple) and consts.instance_class is consts_type

    # Each overload is a function of its own that calls the kernel: an overload that
    # returned the kernel's own Python body would be cached in the kernel's cache slot
    # (same file, name and line) without the kernel's Python wrapper, and a later call of
    # the kernel from Python would load it and crash.
    @overload(sim_step, jit_options={"cache": True})
    def _step(consts, state, a, u0, u1, out):
        if mine(consts):
            return lambda consts, state, a, u0, u1, out: step(consts, state, a, u0, u1, out)

    @overload(sim_key, jit_options={"cache": True})
    def _key(consts, state):
        if mine(consts):
            return lambda consts, state: key(consts, state)

    @overload(sim_terminal, jit_options={"cache": True})
    def _terminal(consts, state):
        if mine(consts):
            return lambda consts, state: terminal(consts, state)


@njit(cache=True)
def noisy_action(a, u0, u1, noise, n_actions):
    """The executed action (Sec. 4.1): a, or min(floor(u1 * A), A - 1) when u0 < noise."""
    if u0 < noise:
        return min(int(u1 * n_actions), n_actions - 1)
    return a


@njit(cache=True)
def step_one(consts, state, a, u0, u1, out):
    """sim_step, callable from Python: one transition into out int64 [S]."""
    return sim_step(consts, state, a, u0, u1, out)


@njit(cache=True)
def step_batch_kernel(consts, states, actions, u, out_states, out_rewards, out_terminal):
    """sim_step on every row: states/out_states int64 [K, S], actions int64 [K], u float64
    [K, 2] (u0, u1); out_rewards float64 [K], out_terminal bool [K]."""
    for k in range(states.shape[0]):
        out_rewards[k], out_terminal[k] = sim_step(consts, states[k], actions[k], u[k, 0],
                                                   u[k, 1], out_states[k])


@njit(cache=True)
def keys_kernel(consts, states, out):
    """sim_key of every row of states int64 [K, S] into out int64 [K]."""
    for k in range(states.shape[0]):
        out[k] = sim_key(consts, states[k])


@njit(cache=True)
def terminal_kernel(consts, states, out):
    """sim_terminal of every row of states int64 [K, S] into out bool [K]."""
    for k in range(states.shape[0]):
        out[k] = sim_terminal(consts, states[k])


class Simulator(ABC):
    """Base class of the refdop simulators.

    Attributes:
        name: the task name used by the CLI ('nav', 'fetch', 'handover').
        action_names: one name per discrete action; the action index is the position.
        state_shape, state_dtype: (S,) and int64, the shape and dtype of every state.
        obs_shape: (C, H, W) of `observe_u8`, the Q-network's input image.
        noise: probability that an action's outcome is randomised (Sec. 4.1).
        cache_images: whether a reader that needs the same states' images again should
            keep them (rendering costs more than a lookup by key) or render anew.
    """

    name: str
    action_names: tuple[str, ...]
    state_shape: tuple[int, ...]
    state_dtype = np.dtype(np.int64)
    obs_shape: tuple[int, int, int]
    noise: float
    cache_images: bool = True

    @property
    def n_actions(self) -> int:
        return len(self.action_names)

    # --- the model: the simulator's kernels -----------------------------------------------
    @abstractmethod
    def jit_kernels(self):
        """The NamedTuple of constants that names this simulator's kernels (module
        docstring); built once, so callers may keep it."""

    @abstractmethod
    def reset(self, rng: np.random.Generator) -> np.ndarray:
        """Draw a start state s_0 from the task's distribution Delta."""

    def step(self, state: np.ndarray, action: int,
             rng: np.random.Generator) -> tuple[np.ndarray, float, bool]:
        """One transition: (s', r(s, a, s') in [0, 1], terminal). `state` is not modified;
        the uniforms are rng.random(2), as one row of `step_batch`'s."""
        if not 0 <= action < self.n_actions:
            raise SimulatorError(f"action must be in [0, {self.n_actions - 1}], got {action!r}")
        u = rng.random(2)
        out = np.empty(self.state_shape, np.int64)
        r, t = step_one(self.jit_kernels(), np.ascontiguousarray(state, np.int64), int(action),
                        u[0], u[1], out)
        return out, float(r), bool(t)

    def step_batch(self, states: np.ndarray, actions: np.ndarray,
                   rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """`step` over a batch: states [K, S], actions [K] -> (next_states [K, S],
        rewards float64 [K], terminals bool [K]); the uniforms are rng.random((K, 2))."""
        return self.step_batch_uniforms(states, actions, rng.random((len(states), 2)))

    def step_batch_uniforms(self, states, actions, u):
        """`step_batch` with its random draws as an input: u float64 [K, 2], row k the
        (u0, u1) of transition k (module docstring). Returns (next_states int64 [K, S],
        rewards float64 [K], terminals bool [K])."""
        states = np.ascontiguousarray(states, np.int64).reshape(-1, *self.state_shape)
        actions = np.ascontiguousarray(actions, np.int64).reshape(-1)
        u = np.ascontiguousarray(u, np.float64)
        k = len(states)
        if u.shape != (k, 2) or actions.shape != (k,):
            raise SimulatorError(f"u must have shape ({k}, 2) and actions ({k},), got "
                                 f"{u.shape} and {actions.shape}")
        if k and (actions.min() < 0 or actions.max() >= self.n_actions):
            raise SimulatorError(f"actions must be in [0, {self.n_actions - 1}], got "
                                 f"{int(actions.min())}..{int(actions.max())}")
        out = (np.empty_like(states), np.empty(k, np.float64), np.empty(k, np.bool_))
        step_batch_kernel(self.jit_kernels(), states, actions, u, *out)
        return out

    def is_terminal(self, state: np.ndarray) -> bool:
        """True when `state` ends the episode (the task is solved)."""
        return bool(self.terminals(np.asarray(state)[None])[0])

    def terminals(self, states: np.ndarray) -> np.ndarray:
        """`is_terminal` over a batch: states [K, S] -> bool [K]."""
        states = np.ascontiguousarray(states, np.int64)
        out = np.empty(len(states), np.bool_)
        terminal_kernel(self.jit_kernels(), states, out)
        return out

    # --- identity -------------------------------------------------------------------------
    def key(self, state: np.ndarray) -> int:
        """The identity of a state, a non-negative int64, used to count explored states
        and to share search statistics between equal states."""
        return int(self.keys(np.asarray(state)[None])[0])

    def keys(self, states: np.ndarray) -> np.ndarray:
        """`key` over a batch: states [K, S] -> int64 [K]."""
        states = np.ascontiguousarray(states, np.int64)
        out = np.empty(len(states), np.int64)
        keys_kernel(self.jit_kernels(), states, out)
        return out

    # --- the state space ------------------------------------------------------------------
    @property
    def n_states(self) -> int | None:
        """How many states the key can tell apart (a bound on the state space the search
        and the counters can meet), or None when that is not worth computing."""
        return None

    def all_states(self) -> np.ndarray | None:
        """Every state the simulator can be in, int64 [n, S] (the exact solver enumerates
        them), or None when the state space is too large to enumerate."""
        return None

    def start_states(self) -> np.ndarray | None:
        """The support of Delta, int64 [n, S]: `reset` draws one of these rows uniformly.
        None when it is too large to enumerate."""
        return None

    @abstractmethod
    def feature_blocks(self) -> list[tuple[str, int, int]]:
        """The one-hot feature layout of a linear Q (TD-search): blocks (name, state
        column, number of values): block k is one-hot in its state component, whose
        values are 0 .. size - 1. Each simulator's module docstring has its table."""

    # --- pictures -------------------------------------------------------------------------
    @abstractmethod
    def observe_u8(self, state: np.ndarray) -> np.ndarray:
        """The observation, the Q-network's input: uint8 [C, H, W], drawn with Pillow."""

    def observe_batch_u8(self, states: np.ndarray) -> np.ndarray:
        """`observe_u8` over a batch: [K, S] -> uint8 [K, C, H, W]."""
        out = np.empty((len(states), *self.obs_shape), np.uint8)
        for i, s in enumerate(states):
            out[i] = self.observe_u8(s)
        return out

    @abstractmethod
    def render_rgb(self, state: np.ndarray) -> np.ndarray:
        """A larger colour frame for people: uint8 [H, W, 3]."""
