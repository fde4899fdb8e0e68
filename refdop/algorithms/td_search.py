"""TD-search (Silver, Sutton & Mueller 2012): linear Sarsa(lambda) on simulated episodes.

Silver, Sutton & Mueller, "Temporal-difference search in computer Go", Machine
Learning 87 (2012), Algorithm 1 (TD search with Sarsa(lambda) and linear function
approximation). At every real state s_t, from a weight vector theta that is never
reset (it persists over real steps and iterations):

    repeat `episodes` times:                      (the paper: "while time available")
        e <- 0                                    clear the eligibility trace
        s <- s_t;  a <- eps-greedy(s; Q)
        repeat until s is terminal, or `length` steps:
            s', r <- simulate(s, a)               sample one transition of the model
            a' <- eps-greedy(s'; Q)
            delta <- r + gamma Q(s', a') - Q(s, a)                 (td_error)
            e <- gamma lambda e + phi(s, a)                        (trace_update)
            theta <- theta + alpha delta e                         (weight_update)
            s, a <- s', a'
    act in the real simulator: a_t = argmax_a Q(s_t, a)

with Q(s, a) = w[a] . phi(s): one weight vector w[a] per action (theta = w, float64
[A, F]) over the binary features phi of refdop.algorithms.features, and
phi(s, a) = phi(s) in row a of an [A, F] array. Where the paper plays Go (gamma = 1,
reward at the end), we add:

- the discount gamma = config.gamma, and at a terminal s' the TD target is
  refdop.values.terminal_target(r) (config.terminal), the rule of the search and of Eq. 1;
- an episode is cut after `length = H + rollout_cap` steps (a DOP descent's depth plus
  one roll-out's cap: the deepest path one DOP search call simulates); the last
  update of a cut episode bootstraps from Q(s', a'), since s' is not terminal;
- alpha = td_alpha / |phi(s)|: every state has one active feature per block, so
  td_alpha is the fraction of delta that one update corrects, on every task;
- ties of the greedy choice inside an episode go to a uniformly random maximiser
  (theta starts at 0, where every action ties); the real action and the policy take
  the lowest index, as refdop.agent.policy.QPolicy does;
- traces accumulate (e += phi), and only the rows of actions taken in the episode are
  nonzero, so only those rows are decayed and updated.

Budget: with td_episodes = 0, the episodes per real step match one DOP search call's
nominal simulator calls, descents * H * (1 + M * rollout_cap) (each executed step plus
its M roll-outs of at most rollout_cap steps; expansions not counted):

    episodes = ceil(descents * H * (1 + M * rollout_cap) / (H + rollout_cap))

(9 episodes of at most 14 steps with the defaults, <= 126 transitions per real step.)

Randomness: episodes (the action choices and the model's noise) draw from the search
stream; s_0 ~ Delta and the real steps from the sim stream, as in DOP's loop.

Counters: sim_calls and updates count the simulated transitions (one Sarsa update
each; the T real steps are not counted, as DOP counts only its search's steps);
states_explored the distinct keys (config.key) of every state the simulated and real
episodes visited; loss the mean |delta| of the iteration. No dataset, no lambda.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from refdop.algorithms.base import Algorithm
from refdop.algorithms.features import OneHotFeatures, features_for
from refdop.config import Validated, param
from refdop.search.explored import ExploredStates
from refdop.values import terminal_target


@dataclass(frozen=True)
class TDParams(Validated):
    """TD-search's own parameters (the `--set` keys td_*); Config holds the shared ones."""

    td_alpha: float = param(1.0, "TD-search step size of linear Sarsa(lambda), divided by the "
                            "number of active features |phi(s)| (chosen on held-out seeds, "
                            "PAPER_NOTES.md)", lo=0.0, lo_open=True)
    td_lambda: float = param(0.8, "TD-search eligibility-trace decay lambda", lo=0.0, hi=1.0)
    td_eps: float = param(0.1, "TD-search epsilon-greedy exploration", lo=0.0, hi=1.0)
    td_episodes: int = param(0, "TD-search simulated episodes per real step; 0 matches DOP's "
                             "search budget: ceil(descents H (1 + M rollout_cap) / (H + "
                             "rollout_cap)) (PAPER_NOTES.md)", lo=0)


# --- kernels: one equation each, and the step that chains them ------------------------


@njit(cache=True)
def phi_into(state, columns, offsets, out):
    """phi(s) as its active indices: out[k] = offsets[k] + state[columns[k]] (int64 [n])."""
    for k in range(columns.shape[0]):
        out[k] = offsets[k] + state[columns[k]]


@njit(cache=True)
def q_row_into(w, idx, out):
    """Q(s, .) = w phi(s): out[a] = sum_k w[a, idx[k]]; w [A, F], idx int64 [n], out [A]."""
    for a in range(w.shape[0]):
        q = 0.0
        for k in range(idx.shape[0]):
            q += w[a, idx[k]]
        out[a] = q


@njit(cache=True)
def q_rows_into(w, idx, out):
    """Q for a batch: idx int64 [K, n] -> out float64 [K, A] (q_row_into per row)."""
    for j in range(idx.shape[0]):
        q_row_into(w, idx[j], out[j])


@njit(cache=True)
def epsilon_greedy(q, eps, u0, u1):
    """With probability eps (u0 < eps) the action floor(u1 A), else a maximiser of q [A],
    the floor(u1 m)-th of the m maximisers in index order."""
    n = q.shape[0]
    if u0 < eps:
        return min(int(u1 * n), n - 1)
    top = q.max()
    m = 0
    for a in range(n):
        if q[a] == top:
            m += 1
    pick = min(int(u1 * m), m - 1)
    for a in range(n):
        if q[a] == top:
            if pick == 0:
                return a
            pick -= 1
    return n - 1  # not reached: q has a maximiser


@njit(cache=True)
def td_error(r, q_sa, q_next, gamma, terminal, y_terminal):
    """delta = r + gamma Q(s', a') - Q(s, a); at a terminal s', delta = y_T - Q(s, a)
    with y_T = terminal_target(r) (refdop.values)."""
    if terminal:
        return y_terminal - q_sa
    return r + gamma * q_next - q_sa


@njit(cache=True)
def trace_update(e, rows, n_rows, a, idx, gamma_lambda):
    """e <- gamma lambda e + phi(s, a) (accumulating). e float64 [A, F]; rows int64 [A]
    holds, in its first n_rows entries, the actions whose row of e may be nonzero.
    Returns the new n_rows."""
    found = False
    for j in range(n_rows):
        row = rows[j]
        found = found or row == a
        for f in range(e.shape[1]):
            e[row, f] *= gamma_lambda
    if not found:
        rows[n_rows] = a
        n_rows += 1
    for k in range(idx.shape[0]):
        e[a, idx[k]] += 1.0
    return n_rows


@njit(cache=True)
def weight_update(w, e, rows, n_rows, step):
    """theta <- theta + alpha delta e, with step = alpha delta, over the nonzero rows of e."""
    for j in range(n_rows):
        row = rows[j]
        for f in range(w.shape[1]):
            w[row, f] += step * e[row, f]


@njit(cache=True)
def sarsa_step(w, e, rows, n_rows, idx, a, r, s2, terminal, y_terminal, columns, offsets,
               idx2, q2, alpha, gamma, lam, eps, u0, u1):
    """One transition (s, a, r, s') of linear Sarsa(lambda), in place on w and e.

    idx int64 [n] is phi(s); s2 int64 [state] is s'; idx2 [n] and q2 [A] receive phi(s')
    and Q(s', .) (untouched at a terminal s'). alpha is already divided by |phi|.
    Returns (a', delta, n_rows), a' = -1 at a terminal s'.
    """
    q_sa = 0.0
    for k in range(idx.shape[0]):
        q_sa += w[a, idx[k]]
    a2 = -1
    q_next = 0.0
    if not terminal:
        phi_into(s2, columns, offsets, idx2)
        q_row_into(w, idx2, q2)
        a2 = epsilon_greedy(q2, eps, u0, u1)
        q_next = q2[a2]
    delta = td_error(r, q_sa, q_next, gamma, terminal, y_terminal)
    n_rows = trace_update(e, rows, n_rows, a, idx, gamma * lam)
    weight_update(w, e, rows, n_rows, alpha * delta)
    return a2, delta, n_rows


# --- the search ------------------------------------------------------------------------


def matched_episodes(config) -> int:
    """Episodes per real step when td_episodes = 0 (module docstring, "Budget")."""
    c = config
    return math.ceil(c.descents * c.H * (1 + c.M * c.rollout_cap) / (c.H + c.rollout_cap))


class SarsaLambda:
    """Simulated episodes of linear Sarsa(lambda) on the weights `w` (float64 [A, F],
    updated in place). Holds the scratch buffers of one episode."""

    def __init__(self, sim, features: OneHotFeatures, w: np.ndarray, config, params: TDParams):
        self.sim, self.features, self.w = sim, features, w
        c, p = config, params
        self.alpha = p.td_alpha / features.n_active
        self.gamma, self.lam, self.eps, self.terminal = c.gamma, p.td_lambda, p.td_eps, c.terminal
        self.length = c.H + c.rollout_cap
        a, n = w.shape[0], features.n_active
        self.e = np.zeros_like(w)
        self.rows = np.zeros(a, np.int64)
        self.idx, self.idx2 = np.empty(n, np.int64), np.empty(n, np.int64)
        self.q = np.empty(a)
        self.visited = np.empty((self.length + 1, *sim.state_shape), sim.state_dtype)

    def greedy(self, s) -> int:
        """argmax_a Q(s, a), lowest index on ties."""
        phi_into(np.asarray(s, np.int64), self.features.columns, self.features.offsets,
                 self.idx)
        q_row_into(self.w, self.idx, self.q)
        return int(np.argmax(self.q))

    def episode(self, s0, rng) -> tuple[np.ndarray, int, float]:
        """One episode from s0 (not terminal): (visited states [n + 1, ...] starting with
        s0, a view valid until the next episode; n transitions = n Sarsa updates; the sum
        of |delta|)."""
        f, sim = self.features, self.sim
        e, rows, w = self.e, self.rows, self.w
        idx, idx2 = self.idx, self.idx2
        s = np.asarray(s0, np.int64)
        self.visited[0] = s
        phi_into(s, f.columns, f.offsets, idx)
        q_row_into(w, idx, self.q)
        u = rng.random(2)
        a = epsilon_greedy(self.q, self.eps, u[0], u[1])
        n_rows, total, n = 0, 0.0, 0
        while n < self.length:
            s2, r, term = sim.step(s, a, rng)
            s2 = np.asarray(s2, np.int64)
            y = float(terminal_target(r, self.gamma, self.terminal)) if term else 0.0
            u = rng.random(2) if not term else (0.0, 0.0)
            a, delta, n_rows = sarsa_step(w, e, rows, n_rows, idx, a, r, s2, term, y,
                                          f.columns, f.offsets, idx2, self.q, self.alpha,
                                          self.gamma, self.lam, self.eps, u[0], u[1])
            n += 1
            total += abs(delta)
            self.visited[n] = s2
            if term:
                break
            s, idx, idx2 = s2, idx2, idx
        e[rows[:n_rows]] = 0.0  # the next episode starts with e = 0
        self.idx, self.idx2 = idx, idx2
        return self.visited[: n + 1], n, total


class LinearQPolicy:
    """pi(s) = argmax_a w[a] . phi(s), lowest index on ties. `w` is used, not copied."""

    def __init__(self, w: np.ndarray, features: OneHotFeatures):
        self.w, self.features = w, features

    def q(self, states) -> np.ndarray:
        """Q(s, .) for states [K, ...] -> float64 [K, A]."""
        idx = np.ascontiguousarray(self.features.index(states))
        out = np.empty((len(idx), self.w.shape[0]))
        q_rows_into(self.w, idx, out)
        return out

    def act(self, states, rng=None) -> np.ndarray:
        return np.argmax(self.q(states), axis=1).astype(np.int64)


class TDSearchPlanner:
    """TD-search acting as a planner (refdop.agent.planner): at every decision, a TD search of
    `episodes` simulated episodes from the decision state on a fresh copy of the learned
    weights, then the greedy action. Draws only from the rng given to `act`; states are
    counted by the simulator's exact key, per decision."""

    def __init__(self, sim, features, w: np.ndarray, config, params: TDParams, episodes: int):
        self.sim, self.w0, self.episodes = sim, w.copy(), episodes
        self.search = SarsaLambda(sim, features, w.copy(), config, params)
        self.decisions = self.states_explored = self.sim_calls = 0

    def act(self, states, rng) -> np.ndarray:
        out = np.empty(len(states), np.int64)
        for k, s in enumerate(states):
            self.search.w[...] = self.w0
            seen = {int(self.sim.key(s))}
            for _ in range(self.episodes if not self.sim.is_terminal(s) else 0):
                visited, n, _ = self.search.episode(s, rng)
                seen.update(self.sim.keys(visited).tolist())
                self.sim_calls += n
            self.states_explored += len(seen)
            out[k] = self.search.greedy(s)
        self.decisions += len(states)
        return out


class TDSearch(Algorithm):
    """TD-search: at each real state, Sarsa(lambda) episodes from it, then a greedy real
    step (module docstring). Learns nothing from the real steps themselves."""

    checkpoints = False

    def __init__(self, sim, config, params, streams, keys):
        super().__init__(sim, config, params, streams, keys)
        self.features = features_for(sim)
        self.w = np.zeros((sim.n_actions, self.features.n_features))  # theta, [A, F]
        self.search = SarsaLambda(sim, self.features, self.w, config, params)
        self.episodes = params.td_episodes or matched_episodes(config)
        self.explored = ExploredStates()
        self.sim_calls = self.updates = 0
        self.loss: float | None = None
        self._policy = LinearQPolicy(self.w.copy(), self.features)

    def _search_from(self, s) -> tuple[int, float]:
        """TD search from the real state s: (transitions simulated, sum of |delta|)."""
        n_all, total = 0, 0.0
        for _ in range(self.episodes):
            visited, n, d = self.search.episode(s, self.streams.search)
            self.explored.add(self.keys.key_fn(visited))
            n_all, total = n_all + n, total + d
        return n_all, total

    def collect(self, i, tick):
        """T real steps (s_0 ~ Delta, again after a terminal); a TD search at each.
        Returns the simulated transitions of the iteration."""
        sim, rng = self.sim, self.streams.sim
        self.explored.start_iteration()
        n_iter, total = 0, 0.0
        s = sim.reset(rng)
        for _t in range(1, self.config.T + 1):
            if sim.is_terminal(s):
                s = sim.reset(rng)
            self.explored.add(self.keys.key_fn(s[None]))
            n, d = self._search_from(s)
            n_iter, total = n_iter + n, total + d
            s, _, _ = sim.step(s, self.search.greedy(s), rng)
            self.explored.add(self.keys.key_fn(s[None]))
            tick()
        self.sim_calls += n_iter
        self.updates += n_iter  # one Sarsa update per simulated transition
        self.loss = total / n_iter if n_iter else None
        return n_iter

    def update(self, i):
        pass  # Sarsa(lambda) updates online, inside collect

    def end_iteration(self, i):
        self._policy = LinearQPolicy(self.w.copy(), self.features)

    def policy(self):
        return self._policy

    def q_values(self, states):
        return self._policy.q(states)

    def planner(self, i, descents=None):
        return TDSearchPlanner(self.sim, self.features, self._policy.w, self.config,
                               self.params, descents or self.config.eval_descents)

    def counters(self):
        return dict(states_explored=self.explored.total,
                    states_new=self.explored.new_this_iteration, states_generated=None,
                    states_generated_new=None, nodes_expanded=None, sim_calls=self.sim_calls,
                    candidates_mean=None, dataset=None, loss=self.loss, lam=None,
                    updates=self.updates)
