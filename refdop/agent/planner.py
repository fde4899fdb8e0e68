"""Planners: an algorithm acting the way it is used, by planning at every step (Sec. 4.1).

A planner is a policy whose every decision may run a search of its own:

    planner.act(states [K, ...], rng) -> int64 [K]     one decision per state
    planner.decisions      decisions taken so far (int)
    planner.states_explored  distinct states its searches explored, summed over decisions
    planner.sim_calls      simulator steps its searches took, summed over decisions

The harness evaluates it on the same fixed episodes as the greedy policy
(refdop.experiment.evaluate) and records explored states and simulator calls per decision.
A planner never touches the training run: it builds its own searches, and draws
only from the rng it is given, which comes from the evaluation stream.
"""

from __future__ import annotations

import numpy as np

from refdop.search import Search
from refdop.search import fastplan as FP
from refdop.search import fasttables as FT
from refdop.search import tree as T


class GreedyPlanner:
    """A planner that does not search: it acts as the wrapped greedy policy (DQN)."""

    def __init__(self, policy):
        self.policy = policy
        self.decisions = self.states_explored = self.sim_calls = 0

    def act(self, states, rng) -> np.ndarray:
        self.decisions += len(states)
        return np.asarray(self.policy.act(states, rng), np.int64)


def root_action(tree, root: int, mode: str) -> int:
    """The action a planner executes after its search from the root node (-1: no edge visited).

        mean:   argmax_a  sum of returns(root, a) / eta(root, a)   over visited a
        visits: argmax_a  eta(root, a), ties broken by the mean return

    Ties left after that go to the lowest action index.
    """
    if root < 0:
        return -1
    eta = tree.eta[root]
    visited = eta > 0
    if not visited.any():
        return -1
    mean = T.mean_values(eta, tree.edge_value_sum[root])
    if mode == "mean":
        return int(np.flatnonzero(visited)[np.argmax(mean[visited])])
    top = np.flatnonzero(eta == eta.max())
    return int(top[np.argmax(mean[top])])


class SearchPlanner:
    """Acts through a fresh search from every decision state: UCT_DOP with the iteration's
    Q and lambda (DOP, Q-CP), or plain UCT (the baselines), `params.descents` descents.

    The search is the training search's code with its own tree, counters and keys;
    the roll-out policy and Q are the algorithm's current ones, read-only. A state
    whose search visits no edge (a terminal state) takes a uniform random action; the
    draw happens for every decision, so the rng stream does not depend on it.
    """

    def __init__(self, sim, rule, params, keys, q_fn, lam: float, rollout_policy,
                 root: str = "mean"):
        self.sim, self.rule, self.params, self.keys = sim, rule, params, keys
        self.q_fn, self.lam, self.rollout_policy, self.root = q_fn, lam, rollout_policy, root
        self.decisions = self.states_explored = self.sim_calls = 0

    def decide(self, s, rng) -> int:
        """One decision: search from state s, then pick the root action."""
        search = Search(self.sim, self.rule, self.params, self.keys.key_fn,
                        self.keys.lookup_fn, capacity=128)
        search.run(s, self.lam, rng, q_fn=self.q_fn, rollout_policy=self.rollout_policy)
        a = root_action(search.tree, search.tree.find(int(self.keys.lookup_fn(s[None])[0])),
                        self.root)
        fallback = int(rng.integers(self.sim.n_actions))
        self.decisions += 1
        self.states_explored += search.explored.total
        self.sim_calls += search.sim_calls
        return a if a >= 0 else fallback

    def act(self, states, rng) -> np.ndarray:
        return np.array([self.decide(s, rng) for s in states], np.int64)


class FastSearchPlanner:
    """SearchPlanner's algorithm in one jitted kernel (refdop.search.fastplan), for
    simulators with jitted dynamics; all decisions of one `act` call are planned together.

    Its random draws are one block of uniforms per `act` call (fastplan's layout), so it
    draws differently from SearchPlanner; both are deterministic. Q rows are computed by
    `q_fn` only for states a search reaches, and kept for the planner's lifetime.
    """

    MISS_BUFFER = 4096
    #: a decision with this many missing Q rows stops early (nav: going on is cheaper, as the
    #: states it discovers are mostly ones the true search needs next)
    MISS_LIMIT = 1 << 30

    def __init__(self, sim, kernels, rule: str, params, q_fn, lam: float, rollout_eps: float,
                 greedy_table=None, root: str = "mean"):
        self.sim, self.args = sim, kernels
        self.q_fn, self.lam, self.rule = q_fn, lam, rule
        p, A = params, sim.n_actions
        self.shape = (p.descents, p.H, FP.row_width(A, p.M, p.rollout_cap))
        self.params = (FP.RULE_IDS[rule], float(lam), float(p.eps_A), p.eps_mode == "offset",
                       float(p.C), float(p.gamma), p.M, p.rollout_cap, p.H, p.descents,
                       p.terminal == "absorbing", float(rollout_eps),
                       FP.GREEDY_Q if q_fn is not None else FP.GREEDY_TABLE, A)
        self.q = FT.KeyTable(A, np.float64)
        empty = np.empty(0, np.int64)
        self.greedy = FT.value_table(*greedy_table) if greedy_table else FT.value_table(empty,
                                                                                        empty)
        self.capacity = min(1 + p.descents * p.H * (A + 1), 4096)
        self.tree = FT.tree_buffers(self.capacity, A)
        self.root_mode = 0 if root == "mean" else 1
        self.decisions = self.states_explored = self.sim_calls = 0

    def _fill(self, misses: np.ndarray) -> None:
        """Compute and store the Q rows of the missed states (each new key once)."""
        keys = self.sim.keys(misses)
        _, first = np.unique(keys, return_index=True)
        first.sort()
        new = [k for k in first if FP.tt_find(self.q.keys_arr, self.q.rows_arr, keys[k]) < 0]
        if new:
            self.q.add(keys[new], np.asarray(self.q_fn(misses[new]), np.float64))

    def act(self, states, rng) -> np.ndarray:
        K, A = len(states), self.sim.n_actions
        roots = np.ascontiguousarray(states, np.int64)
        U = rng.random((K, *self.shape))
        fallback = rng.integers(0, A, K)
        terminal = np.array([self.sim.is_terminal(s) for s in roots], np.bool_)
        action, status = np.full(K, -1, np.int64), np.zeros(K, np.int64)
        explored, calls = np.zeros(K, np.int64), np.zeros(K, np.int64)
        todo = np.arange(K)
        zero = np.zeros(A)
        while todo.size:
            misses = np.empty((self.MISS_BUFFER, roots.shape[1]), np.int64)
            qt = (self.q.keys_arr, self.q.rows_arr, self.q.values, self.q.best, *self.greedy,
                  misses, 0, zero)
            n_miss = FP.plan_decisions(roots, terminal, todo, U, self.args, self.params, qt,
                                       self.tree, self.MISS_LIMIT, action, status, explored,
                                       calls, self.root_mode)
            if n_miss:
                self._fill(misses[: min(n_miss, self.MISS_BUFFER)])
            if (status[todo] == FP.FULL).any():
                self.capacity *= 2
                self.tree = FT.tree_buffers(self.capacity, A)
            todo = todo[status[todo] != FP.OK]
        self.decisions += K
        self.states_explored += int(explored.sum())
        self.sim_calls += int(calls.sum())
        return np.where(action >= 0, action, fallback).astype(np.int64)
