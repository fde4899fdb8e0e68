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

from refdop.search import kernel as K
from refdop.search.search import plan
from refdop.search.tables import QRows
from refdop.search.tree import Tree


class GreedyPlanner:
    """A planner that does not search: it acts as the wrapped greedy policy (DQN)."""

    def __init__(self, policy):
        self.policy = policy
        self.decisions = self.states_explored = self.sim_calls = 0

    def act(self, states, rng) -> np.ndarray:
        self.decisions += len(states)
        return np.asarray(self.policy.act(states, rng), np.int64)


class SearchPlanner:
    """Acts through a fresh search from every decision state: UCT_DOP with the iteration's
    Q and lambda (DOP, Q-CP), or plain UCT (the baselines), `params.descents` descents,
    then the root action (refdop.search.tree.root_action, `root`).

    It runs the one search kernel (refdop.search.kernel) on a tree of its own, reset for
    every decision; all decisions of one `act` call are planned together. Its random
    draws are one block of uniforms per `act` call, rng.random((K, D, H, row_width)),
    then one fallback action per decision, rng.integers(0, A, K), taken where the root
    had no visited edge (a terminal state). Q rows come from `q_fn` (None for the
    baselines), computed only for the states a search reaches and kept for the planner's
    lifetime; `rollout` is the roll-out policy ('q': greedy in those rows; 'tree':
    greedy in `policy_tree`, the training tree, read only).
    """

    def __init__(self, sim, rule: str, params, q_fn, lam: float, rollout: str,
                 policy_tree: Tree | None = None, root: str = "mean"):
        self.sim, self.rule, self.params, self.lam = sim, rule, params, lam
        self.rollout, self.policy_tree, self.root = rollout, policy_tree, root
        A = sim.n_actions
        self.q = QRows(q_fn, A, sim) if q_fn is not None else None
        self.shape = (params.descents, params.H, K.row_width(A, params.M, params.rollout_cap))
        cap = min(1 + params.descents * params.H * (A + 1), 4096)
        self.tree = Tree(A, sim.state_shape[0], cap)
        self.decisions = self.states_explored = self.sim_calls = 0

    def act(self, states, rng) -> np.ndarray:
        k, A = len(states), self.sim.n_actions
        roots = np.ascontiguousarray(states, np.int64)
        U = rng.random((k, *self.shape))
        fallback = rng.integers(0, A, k)
        action, explored, calls, self.tree = plan(
            self.sim, self.rule, self.params, self.lam, roots, U, self.q, self.rollout,
            self.policy_tree, self.tree, self.root)
        self.decisions += k
        self.states_explored += int(explored.sum())
        self.sim_calls += int(calls.sum())
        return np.where(action >= 0, action, fallback).astype(np.int64)
