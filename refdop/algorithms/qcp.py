"""Q-CP (Riccio et al. 2018), DOP's predecessor: DOP's loop and search with a tabular Q.

How this reconstruction follows from the DOP paper: Q-CP enhances UCT "with an
external action-value function approximator, that selects admissible actions and
consequently drives the node-expansion phase" (Sec. 1); like TD-search it reduces the
variance of the value estimates by temporal-difference learning (Sec. 2); DOP "builds
on Q-CP", whose Algorithm 1 is described "by adapting its discussion to the
representation adopted in DOP" (Sec. 3.2), and it "change[s] the representation
adopted in [Q-CP] and approximate[s] the action values using a deep neural network"
(Sec. 3.1), which leaves Q-CP its "reduced representational power" (Sec. 4.2). So
Q-CP here is DOP with the representation swapped and nothing else: Algorithm 1's loop
(refdop.algorithms.dop.DOP.collect), the same UCT_DOP search code with the admissible rule of
Eq. 2, and Q a table over state keys learned by Q-learning with the paper's
alpha = 0.15 (config.qcp_alpha). The Q-CP paper itself was not used in full: this is a
reconstruction from the DOP paper's description, and whatever representation and
learning schedule Q-CP used are not reproduced.

The learner (the hook refdop.algorithms.dop.DOP.make_learner):

- Q(s, .) is one row per state key (config.key's identity; rows are added with key_fn
  and read with its read-only twin lookup_fn): a dict key -> row over a float64
  [rows, A] array. A state never aggregated, or aggregated but never updated, takes
  Q(s, a) = qcp_q0 (default 0) for every action. Every action of such a state ties,
  so Eq. 2, which admits every maximiser, admits them all (the search expands it like
  vanilla UCT), and the greedy policy takes action 0 there.
- aggregate(batch) is Alg. 1 line 3: the executed transitions join D^{0:i}, stored as
  (row of s, a, r, row of s', terminal, y_T) with y_T = refdop.values.terminal_target(r).
- update(i) is Q.UPDATE(D^{0:i}) as DOP's (refdop.nn.train.q_update), once per
  iteration (or every step with config.update = 'step'): config.passes passes, each
  over one permutation of D^{0:i} drawn from the minibatch stream, with one tabular
  Q-learning update per transition in that order (a table needs no mini-batches):

      Q(s, a) <- Q(s, a) + alpha (y - Q(s, a)),
      y = r + gamma max_a' Q(s', a')      (y = y_T at a terminal s')

  The loss is the mean of (y - Q(s, a))^2 / 2 before each update, Eq. 1's L.
- next_policy() is line 4: pi^i = argmax_a Q(s, a) (lowest index on ties) on a
  frozen copy of the table; pi^0 is uniform random (config.pi0 = 'random') or greedy
  in the empty table ('greedy'), as in DOP.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from refdop.agent.policy import RandomPolicy
from refdop.algorithms.base import Keys, Rollout
from refdop.config import Validated, param
from refdop.search import Transitions
from refdop.values import terminal_target


@dataclass(frozen=True)
class QCPParams(Validated):
    """Q-CP's own parameters (the `--set` keys qcp_*); Config holds the shared ones."""

    qcp_alpha: float = param(0.15, "Q-CP tabular Q-learning rate (the paper's alpha)", lo=0.0,
                             lo_open=True, hi=1.0)
    qcp_q0: float = param(0.0, "Q-CP: Q of a (state, action) never updated", lo=-1e6, hi=1e6)



@njit(cache=True)
def q_learning_update(q, s, a, r, s2, terminal, y_terminal, alpha, gamma):
    """Q(s, a) <- Q(s, a) + alpha (y - Q(s, a)), y = r + gamma max_a' Q(s', a') (y_T at a
    terminal s'), on the table q float64 [rows, A] with s, s2 row indices; returns
    y - Q(s, a) before the update."""
    y = y_terminal if terminal else r + gamma * q[s2].max()
    delta = y - q[s, a]
    q[s, a] += alpha * delta
    return delta


@njit(cache=True)
def q_learning_pass(q, s, a, r, s2, terminal, y_terminal, order, alpha, gamma):
    """One pass of q_learning_update over the transitions in `order` (int64 [n]); the
    transitions are arrays [N] (s, s2 int64 rows, a int64, r, y_terminal float64,
    terminal bool). Returns the sum of (y - Q(s, a))^2 / 2 before each update."""
    loss = 0.0
    for j in order:
        d = q_learning_update(q, s[j], a[j], r[j], s2[j], terminal[j], y_terminal[j], alpha,
                              gamma)
        loss += 0.5 * d * d
    return loss


class TabularQ:
    """Q as a table: `index` maps a state key to its row of `values` (float64 [cap, A],
    the first len(index) rows in use); every other key reads `q0` everywhere."""

    def __init__(self, n_actions: int, q0: float, capacity: int = 1024):
        self.q0 = float(q0)
        self.values = np.full((capacity, n_actions), self.q0)
        self.index: dict[int, int] = {}

    def rows(self, keys) -> np.ndarray:
        """The rows of keys int64 [K] -> int64 [K], a new q0 row for each new key."""
        index, out = self.index, []
        for k in np.asarray(keys, np.int64).tolist():
            row = index.get(k)
            if row is None:
                row = index[k] = len(index)
            out.append(row)
        if len(index) > len(self.values):  # grow by doubling, new rows at q0
            grown = np.full((max(2 * len(self.values), len(index)), self.values.shape[1]),
                            self.q0)
            grown[: len(self.values)] = self.values
            self.values = grown
        return np.array(out, np.int64)

    def q(self, keys) -> np.ndarray:
        """Q(s, .) of keys int64 [K] -> float64 [K, A] (q0 rows for unknown keys)."""
        rows = np.array([self.index.get(k, -1) for k in np.asarray(keys, np.int64).tolist()],
                        np.int64)
        out = np.full((len(rows), self.values.shape[1]), self.q0)
        known = rows >= 0
        out[known] = self.values[rows[known]]
        return out

    def copy(self) -> TabularQ:
        other = TabularQ.__new__(TabularQ)
        other.q0, other.index = self.q0, dict(self.index)
        other.values = self.values[: len(self.index)].copy()
        return other


class TabularQPolicy:
    """pi(s) = argmax_a Q(s, a) over a frozen table (lowest index on ties), keyed by the
    read-only `lookup_fn`."""

    def __init__(self, table: TabularQ, lookup_fn):
        self.table, self.lookup_fn = table, lookup_fn

    def q(self, states) -> np.ndarray:
        return self.table.q(self.lookup_fn(states))

    def act(self, states, rng=None) -> np.ndarray:
        return np.argmax(self.q(states), axis=1).astype(np.int64)


class QCPLearner:
    """Q-CP's Learner (refdop.algorithms.base): the table, D^{0:i} and Q-learning (module
    docstring)."""

    def __init__(self, sim, config, params: QCPParams, streams, search):
        self.sim, self.config, self.params, self.streams = sim, config, params, streams
        self.keys = Keys(search.key_fn, search.lookup_fn)
        self.table = TabularQ(sim.n_actions, params.qcp_q0)
        self._d = {f: np.empty(0, t) for f, t in (("s", np.int64), ("a", np.int64),
                                                  ("r", np.float64), ("s2", np.int64),
                                                  ("terminal", bool), ("y", np.float64))}
        self.loss: float | None = None
        self.updates = 0  # tabular Q-learning updates so far
        self.previous = (RandomPolicy(sim.n_actions) if config.pi0 == "random"
                         else TabularQPolicy(self.table.copy(), self.keys.lookup_fn))  # pi^0

    def q_fn(self, states) -> np.ndarray:
        """Q for the search: states [K, ...] -> float64 [K, A]. The live table, which
        changes only in update(), so with update = 'iteration' it equals pi^{i-1}'s."""
        return self.table.q(self.keys.lookup_fn(states))

    def dataset_size(self) -> int:
        return len(self._d["a"])

    def rollout(self) -> Rollout:
        """pi^{i-1} for the roll-outs: greedy in the frozen table, uniform for pi^0."""
        if isinstance(self.previous, TabularQPolicy):
            return Rollout("q", self.previous.q)
        return Rollout("random")

    def aggregate(self, batch: Transitions) -> None:
        """Alg. 1 line 3: D^{0:i} <- D^i U D^{0:i-1}."""
        c = self.config
        new = dict(s=self.table.rows(self.keys.key_fn(batch.states)),
                   a=np.asarray(batch.actions, np.int64),
                   r=np.asarray(batch.rewards, np.float64),
                   s2=self.table.rows(self.keys.key_fn(batch.next_states)),
                   terminal=np.asarray(batch.terminals, bool),
                   y=terminal_target(np.asarray(batch.rewards, np.float64), c.gamma,
                                     c.terminal))
        self._d = {f: np.concatenate([self._d[f], new[f]]) for f in self._d}

    def update(self, i: int, tick=None) -> None:
        """Q.UPDATE(D^{0:i}): config.passes seeded passes of Q-learning (module docstring).
        Skipped while D^{0:i} is empty."""
        n, c, d = self.dataset_size(), self.config, self._d
        if n == 0:
            return
        loss = 0.0
        for _ in range(c.passes):
            order = self.streams.minibatch.permutation(n).astype(np.int64)
            loss += q_learning_pass(self.table.values, d["s"], d["a"], d["r"], d["s2"],
                                    d["terminal"], d["y"], order, self.params.qcp_alpha,
                                    c.gamma)
            if tick is not None:  # one pass: progress for long updates
                tick()
        self.loss = loss / (n * c.passes)
        self.updates += n * c.passes

    def next_policy(self):
        """Alg. 1 line 4: pi^i(s) = argmax_a Q(s, a), frozen for iteration i+1."""
        self.previous = TabularQPolicy(self.table.copy(), self.keys.lookup_fn)
        return self.previous

    def policy(self):
        return self.previous

    def planning(self):
        """(q_fn, Rollout) of pi^i for a planner: reads of a frozen table."""
        policy = self.previous
        if not isinstance(policy, TabularQPolicy):  # pi^0 random: Q is the table as it is
            policy = TabularQPolicy(self.table.copy(), self.keys.lookup_fn)
        return policy.q, Rollout("q", policy.q)

    def counters(self) -> dict:
        return dict(dataset=self.dataset_size(), loss=self.loss, updates=self.updates)

    def checkpoint(self):
        return None  # the table is not a QNetwork

