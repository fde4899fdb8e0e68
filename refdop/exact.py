"""Ground truth for Q: the exact solution of the simulators whose states can be enumerated.

nav (3,360 states x 125 actions) and fetch (150,192 x 10) list every state, so their MDP
can be solved exactly; handover's continuous 18-component state cannot. From one table
of the simulator's own step (`transitions`): Q*_gamma, the fixed point of Eq. 1's target
(`solve_q_star`), and the optimum of the evaluation protocol, V_n for n = 0..H with its
actions (`solve_horizon`); refdop.agent.reference.OptimalPolicy acts by V_n. Noise
(Sec. 4.1): the executed action b is the intended a with probability 1 - noise, else
uniform (possibly a itself):

    P(b | a) = (1 - noise) [b == a] + noise / A.

Each part is solved once per configuration, in an in-process cache keyed by a canonical
identity: the simulator's class, its jitted model's constants (`jit_kernels()`) and its
public attributes (arrays by content hash; not obs_shape, as pictures do not change the
MDP; private attributes are caches and pictures), plus gamma and the terminal mode, or
the horizon. A simulator holding a value of another type is solved without caching.
The transition table, the part that costs seconds on fetch, is also kept on disk
(sims.disk_cache), so the processes of a sweep build it once per machine.
"""

from __future__ import annotations

import dataclasses
import hashlib
import math
from collections import OrderedDict
from dataclasses import dataclass, field

import numpy as np
from numba import njit

from refdop.errors import RefdopError
from refdop.values import TERMINAL_MODES, terminal_target
from sims import disk_cache

#: a Q* solve stops when max_{s,a} |T Q - Q| falls below this (T: Eq. 1's target, exact)
TOLERANCE = 1e-9
MAX_SWEEPS = 10_000
CACHE_SIZE = 6  # solved parts kept (a fetch table, Q* or V_n is 12-40 MB)
#: the sources a transition table is a function of (its disk cache's key)
_TABLE_DEPS = ("sims/*.py", "refdop/exact.py")


@njit(cache=True)
def _backup(nxt, r, term, y_end, g, stay, spread, v_next, q, v_out, a_out):
    """Eq. 1's target (Sec. 3.1) as one Bellman backup of every state, in place; returns
    max |Q_new - Q_old| (the residual of Q_old when v_next = max Q_old).

        y(s, b) = y_end(s, b) if s'(s, b) is terminal, else r(s, b) + g v_next(s'(s, b))
        Q(s, a) = (1 - noise) y(s, a) + (noise / A) sum_b y(s, b)   (stay, spread)
        v_out(s) = max_a Q(s, a), a_out(s) = the lowest maximiser

    The noise part does not depend on a, so one pass over b serves every a. nxt int64
    [n, A], r float64 [n, A], term bool [n, A], y_end float64 [n, A] (read where term),
    v_next float64 [m], q float64 [n, A] (old in, new out), v_out [n], a_out int64 [n].
    """
    A = nxt.shape[1]
    y = np.empty(A)
    res = 0.0
    for s in range(nxt.shape[0]):
        total = 0.0
        for b in range(A):
            y[b] = y_end[s, b] if term[s, b] else r[s, b] + g * v_next[nxt[s, b]]
            total += y[b]
        noise_part = spread * total
        best, arg = -np.inf, 0
        for a in range(A):
            qa = stay * y[a] + noise_part
            res = max(res, abs(qa - q[s, a]))
            q[s, a] = qa
            if qa > best:
                best, arg = qa, a
        v_out[s], a_out[s] = best, arg
    return res


def _frozen(*arrays):
    """The arrays, made read-only: cached solutions are shared by every caller."""
    for a in arrays:
        a.flags.writeable = False
    return arrays


@dataclass(frozen=True)
class Transitions:
    """The MDP of a simulator, states sorted by key (row i of every array is state i):
    states int64 [n, S], keys int64 [n] (increasing), next int64 [n, A] (the row of
    s'(s, b)), reward float64 [n, A] (r(s, b)), terminal_next bool [n, A] (s' terminal),
    terminal bool [n] (the state itself is terminal), start_index int64 [m] (rows of
    sim.start_states(), the support of Delta), noise, n_actions."""

    name: str
    states: np.ndarray
    keys: np.ndarray
    next: np.ndarray
    reward: np.ndarray
    terminal_next: np.ndarray
    terminal: np.ndarray
    start_index: np.ndarray
    noise: float
    n_actions: int
    key_fn: object = field(repr=False, compare=False)  # the simulator's `keys`

    @property
    def n_states(self) -> int:
        return len(self.keys)

    def index(self, states) -> np.ndarray:
        """Rows of `states` [K, S] in the enumeration, int64 [K]; RefdopError if one is absent."""
        idx = _find(self.states, self.keys, self.key_fn, states)
        if (idx < 0).any():
            raise RefdopError(f"state {np.asarray(states)[np.argmin(idx)].tolist()} is not one "
                              f"of the {self.n_states} enumerated states of {self.name}")
        return idx


def _find(table_states, sorted_keys, key_fn, states) -> np.ndarray:
    """Row of each state [K, S] among table_states (binary search on the sorted keys, then
    the rows compared), -1 where absent: int64 [K]."""
    states = np.asarray(states)
    if states.ndim != 2 or states.shape[1] != table_states.shape[1]:
        raise RefdopError(f"states must have shape [K, {table_states.shape[1]}], "
                          f"got {states.shape}")
    keys = np.asarray(key_fn(states), np.int64) if len(states) else np.empty(0, np.int64)
    j = np.minimum(np.searchsorted(sorted_keys, keys), len(sorted_keys) - 1)
    ok = np.all(table_states[j] == states, axis=1) & (sorted_keys[j] == keys)
    return np.where(ok, j, -1).astype(np.int64)


def _build_transitions(sim) -> Transitions:
    """Step every enumerated state under every action once, noise switched off by u0 = 1."""
    X = sim.all_states()
    if X is None:
        raise RefdopError(f"{sim.name}'s state cannot be enumerated: all_states() is None for "
                          f"its {int(np.prod(sim.state_shape))}-component state; the exact "
                          "solver covers nav and fetch")
    X = np.ascontiguousarray(X, np.int64)
    keys = np.asarray(sim.keys(X), np.int64)
    order = np.argsort(keys, kind="stable")
    X, keys = X[order], keys[order]
    if len(keys) == 0 or np.any(np.diff(keys) == 0):
        raise RefdopError(f"{sim.name}: all_states() must list states with distinct keys, "
                          f"got {len(keys)} rows and {len(np.unique(keys))} keys")
    n, A = len(X), sim.n_actions
    nxt, rew, tn = np.empty((n, A), np.int64), np.empty((n, A)), np.empty((n, A), np.bool_)
    u = np.tile([1.0, 0.0], (n, 1))  # u0 = 1 is never below noise: the intended action
    for b in range(A):
        s2, rb, tb = sim.step_batch_uniforms(X, np.full(n, b, np.int64), u)
        j = _find(X, keys, sim.keys, s2)
        if (j < 0).any():
            k = np.argmin(j)
            raise RefdopError(f"{sim.name}: the step from state {X[k].tolist()} under action "
                              f"{b} reaches {s2[k].tolist()}, which all_states() does not list")
        nxt[:, b], rew[:, b], tn[:, b] = j, rb, tb
    terminal = np.zeros(n, np.bool_)
    terminal[nxt[tn]] = True
    if terminal[nxt[~tn]].any():
        raise RefdopError(f"{sim.name}: a state is reported terminal by one step and not by "
                          "another; terminal must depend on s' alone")
    for i in np.flatnonzero(np.bincount(nxt.ravel(), minlength=n) == 0):  # no step enters
        terminal[i] = bool(sim.is_terminal(X[i]))  # them: ask the simulator
    t = Transitions(sim.name, X, keys, nxt, rew, tn, terminal, np.empty(0, np.int64),
                    float(sim.noise), A, sim.keys)
    t = dataclasses.replace(t, start_index=t.index(np.asarray(sim.start_states(), np.int64)))
    _frozen(X, keys, nxt, rew, tn, terminal, t.start_index)
    return t


@dataclass(frozen=True)
class QStar:
    """Q*_gamma of Eq. 1's target (Sec. 3.1), exact to `residual`.

    q float64 [n, A] (rows as table.states); sweeps: value-iteration sweeps from Q = 0;
    residual: max_{s,a} |T Q - Q| of the returned Q, terminal states included, so
    |Q - Q*| <= residual / (1 - gamma) everywhere.
    """

    table: Transitions
    gamma: float
    terminal: str
    q: np.ndarray
    sweeps: int
    residual: float

    def rows(self, states) -> np.ndarray:
        """Q*(s, .) for states [K, S] -> float64 [K, A]."""
        return self.q[self.table.index(states)]


@dataclass(frozen=True)
class FiniteHorizon:
    """The optimum of the evaluation: `horizon` undiscounted steps, absorbing goal.

    values float64 [H + 1, n]: V_n(s), the best expected cumulative reward with n steps
    to go; greedy int16 [H + 1, n]: the action that attains it (row 0 unused, zeros).
    """

    table: Transitions
    horizon: int
    values: np.ndarray
    greedy: np.ndarray

    def actions(self, states, steps_to_go: int) -> np.ndarray:
        """The optimal actions with `steps_to_go` in [1, H] steps left: int64 [K]."""
        if not 1 <= steps_to_go <= self.horizon:
            raise RefdopError(f"steps_to_go must be an integer in [1, {self.horizon}], "
                              f"got {steps_to_go!r}")
        return self.greedy[steps_to_go, self.table.index(states)].astype(np.int64)

    def q_values(self, states, steps_to_go: int) -> np.ndarray:
        """Q_n(s, a) = sum_b P(b | a) y_n(s, b) (horizon_values' formula) with n =
        steps_to_go, for states [K, S] -> float64 [K, A]: the worth of each action when
        the optimum is followed afterwards."""
        if not 1 <= steps_to_go <= self.horizon:
            raise RefdopError(f"steps_to_go must be an integer in [1, {self.horizon}], "
                              f"got {steps_to_go!r}")
        t, n = self.table, steps_to_go
        rows = t.index(states)
        nxt, r, end = t.next[rows], t.reward[rows], t.terminal_next[rows]
        y = np.where(end, n * r, r + self.values[n - 1][nxt])  # [K, A]: action b executed
        A = y.shape[1]
        return (1.0 - t.noise) * y + (t.noise / A) * y.sum(axis=1, keepdims=True)

    @property
    def mean_optimum(self) -> float:
        """mean over the support of Delta of V_H(s): the best mean evaluation reward."""
        return float(self.values[self.horizon, self.table.start_index].mean())


@dataclass(frozen=True)
class Solution:
    """Both exact parts for one configuration (`solve`)."""

    q_star: QStar
    finite: FiniteHorizon


def q_star_values(table: Transitions, gamma: float, terminal: str, tol: float = TOLERANCE,
                  max_sweeps: int = MAX_SWEEPS) -> tuple[np.ndarray, int, float]:
    """Eq. 1, Sec. 3.1: Q*_gamma, the fixed point of the TD target, by value iteration.

    Returns (q float64 [n, A], sweeps, residual). Q(s, a) = sum_b P(b | a) y(s, b) with
        y(s, b) = terminal_target(r, gamma, mode)        if s' is terminal
                  (absorbing: r / (1 - gamma); mask: r)
                = r + gamma max_a' Q(s', a')             otherwise,
    the training's TD target (refdop.values): what Q_theta would converge to with every
    transition in D. Terminal states are backed up by the same formula.
    """
    _check(gamma=gamma, terminal=terminal)
    n, A = table.next.shape
    stay, spread = 1.0 - table.noise, table.noise / A
    y_end = np.where(table.terminal_next, terminal_target(table.reward, gamma, terminal), 0.0)
    q, v, v_new, arg = np.zeros((n, A)), np.zeros(n), np.empty(n), np.empty(n, np.int64)
    args = (table.next, table.reward, table.terminal_next, y_end, float(gamma), stay, spread)
    sweeps, res = 0, math.inf
    while res >= tol:
        if sweeps == max_sweeps:
            raise RefdopError(f"value iteration did not reach a residual below {tol:g} in "
                              f"{max_sweeps} sweeps (gamma = {gamma!r}); raise max_sweeps")
        res = _backup(*args, v, q, v_new, arg)
        v, v_new = v_new, v
        sweeps += 1
    residual = _backup(*args, v, q.copy(), v_new, arg)  # T Q - Q of the Q returned
    return q, sweeps, float(residual)


def horizon_values(table: Transitions, horizon: int) -> tuple[np.ndarray, np.ndarray]:
    """The optimum of the evaluation (Sec. 4, our reading in refdop.experiment.evaluate),
    by backward induction: (values float64 [H + 1, n], greedy int16 [H + 1, n]).

        V_0(s) = 0
        V_n(s) = max_a sum_b P(b | a) y_n(s, b),
        y_n(s, b) = n r(s, b)                  if s' is terminal (it pays r at each of the
                                               n steps left: refdop.experiment.evaluate)
                  = r(s, b) + V_{n-1}(s')      otherwise.
    Ties go to the lowest action index.
    """
    _check(horizon=horizon)
    n, A = table.next.shape
    values = np.zeros((horizon + 1, n))
    greedy = np.zeros((horizon + 1, n), np.int16)
    end_r = np.where(table.terminal_next, table.reward, 0.0)
    q, arg = np.zeros((n, A)), np.empty(n, np.int64)
    for k in range(1, horizon + 1):
        _backup(table.next, table.reward, table.terminal_next, k * end_r, 1.0,
                1.0 - table.noise, table.noise / A, values[k - 1], q, values[k], arg)
        greedy[k] = arg
    return values, greedy


# --- the cache ---------------------------------------------------------------------------
_CACHE: OrderedDict = OrderedDict()


def clear_cache() -> None:
    """Forget every solved part (memory; tests)."""
    _CACHE.clear()


def identity(sim) -> tuple | None:
    """The canonical identity of a simulator's MDP (module docstring), None if unknown."""
    kernels = getattr(sim, "jit_kernels", None)
    parts = [("jit_kernels", tuple(kernels()))] if callable(kernels) else []
    parts += [(k, v) for k, v in sorted(vars(sim).items())
              if not k.startswith("_") and k != "obs_shape"]
    f = _fingerprint(parts)
    return None if f is None else (f"{type(sim).__module__}.{type(sim).__qualname__}", f)


def _fingerprint(v):
    """A hashable, exact stand-in for v, or None for a type it does not know."""
    if v is None or isinstance(v, (bool, int, float, str, np.generic, np.dtype)):
        return (type(v).__name__, str(v) if isinstance(v, np.dtype) else v)
    if isinstance(v, np.ndarray):
        return ("array", v.dtype.str, v.shape,
                hashlib.sha256(np.ascontiguousarray(v).tobytes()).hexdigest())
    if isinstance(v, (tuple, list)):
        parts = tuple(_fingerprint(x) for x in v)
        return None if any(p is None for p in parts) else ("seq", parts)
    return None


def _cached(key, make):
    """make(), or its cached result for `key` = (kind, identity, ...); LRU of CACHE_SIZE."""
    if key[1] is None:
        return make()
    if key not in _CACHE:
        _CACHE[key] = make()
        while len(_CACHE) > CACHE_SIZE:
            _CACHE.popitem(last=False)
    _CACHE.move_to_end(key)
    return _CACHE[key]


_TABLE_FIELDS = ("states", "keys", "next", "reward", "terminal_next", "terminal",
                 "start_index")


def _table_arrays(sim) -> dict[str, np.ndarray]:
    """The arrays of a freshly built table, by field name (what the disk cache stores)."""
    t = _build_transitions(sim)
    return {f: getattr(t, f) for f in _TABLE_FIELDS}


def transitions(sim) -> Transitions:
    """The transition table of `sim` (cached per identity, in memory and on disk:
    sims.disk_cache). RefdopError for handover."""
    ident = identity(sim)
    if ident is None:
        return _build_transitions(sim)

    def from_disk() -> Transitions:
        arrays = disk_cache.cached(f"exact-{sim.name}", repr(ident), _TABLE_DEPS,
                                   _TABLE_FIELDS, lambda: _table_arrays(sim))
        return Transitions(sim.name, *_frozen(*(arrays[f] for f in _TABLE_FIELDS)),
                           float(sim.noise), sim.n_actions, sim.keys)

    return _cached(("table", ident), from_disk)


def solve_q_star(sim, gamma: float = 0.8, terminal: str = "absorbing") -> QStar:
    """Q*_gamma of `sim` (`q_star_values`), cached per (identity, gamma, terminal)."""
    _check(gamma=gamma, terminal=terminal)

    def make() -> QStar:
        table = transitions(sim)
        q, sweeps, residual = q_star_values(table, gamma, terminal)
        return QStar(table, float(gamma), terminal, _frozen(q)[0], sweeps, residual)

    return _cached(("q", identity(sim), float(gamma), terminal), make)


def solve_horizon(sim, horizon: int = 20) -> FiniteHorizon:
    """V_n and the optimal actions of `sim` (`horizon_values`), cached per (identity, H)."""
    _check(horizon=horizon)

    def make() -> FiniteHorizon:
        table = transitions(sim)
        return FiniteHorizon(table, horizon, *_frozen(*horizon_values(table, horizon)))

    return _cached(("h", identity(sim), horizon), make)


def solve(sim, gamma: float = 0.8, terminal: str = "absorbing", horizon: int = 20) -> Solution:
    """Q*_gamma and the finite-horizon optimum of `sim` (the paper's gamma, 20 steps)."""
    return Solution(solve_q_star(sim, gamma, terminal), solve_horizon(sim, horizon))


def solve_config(sim, config) -> Solution:
    """`solve` with a Config's gamma, terminal and eval_horizon; the simulator must have
    the config's noise (build it with refdop.experiment.harness.make_sim)."""
    if float(sim.noise) != float(config.noise):
        raise RefdopError(f"the simulator's noise {sim.noise!r} differs from the config's "
                          f"{config.noise!r}; build it with harness.make_sim(task, config)")
    return solve(sim, config.gamma, config.terminal, config.eval_horizon)


def _check(gamma=0.0, terminal="mask", horizon=1) -> None:
    """RefdopError naming the first argument out of its range."""
    if (isinstance(gamma, bool) or not isinstance(gamma, (int, float))
            or not math.isfinite(gamma) or not 0.0 <= gamma < 1.0):
        raise RefdopError(f"gamma must be a number in [0, 1), got {gamma!r}")
    if terminal not in TERMINAL_MODES:
        raise RefdopError(f"terminal must be one of {', '.join(TERMINAL_MODES)}, "
                          f"got {terminal!r}")
    if not isinstance(horizon, (int, np.integer)) or isinstance(horizon, bool) or horizon < 1:
        raise RefdopError(f"horizon must be an integer >= 1, got {horizon!r}")
