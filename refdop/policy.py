"""Policies: what every algorithm returns, and what the evaluation and roll-outs run.

A policy maps a batch of states to actions: `act(states [K, ...], rng) -> int64 [K]`.

    QPolicy        pi(s) = argmax_a Q_theta(s, a)               (DOP, Alg. 1 line 4)
    TreePolicy     the action with the best mean backed-up return in the persistent
                   search statistics of s; a seeded random action where s is unseen
                   (vanilla-UCT, random-UCT)
    RandomPolicy   uniform over actions (pi^0)
    EpsilonGreedy  with probability eps a uniform action, else the wrapped policy's
                   (the roll-out policy of Sec. 3.2 step 2c)
"""

from __future__ import annotations

import numpy as np

from refdop.search import tree as T


class RandomPolicy:
    """Uniform random actions."""

    def __init__(self, n_actions: int):
        self.n_actions = n_actions

    def act(self, states, rng):
        return rng.integers(0, self.n_actions, len(states)).astype(np.int64)


class QPolicy:
    """pi(s) = argmax_a Q_theta(s, a) (lowest index on ties). `net` is used, not copied."""

    def __init__(self, net, sim):
        self.net, self.sim = net, sim

    def q(self, states) -> np.ndarray:
        """Q_theta(s, .) for states [K, ...] -> float64 [K, A]."""
        obs = self.sim.observe_batch_u8(states).astype(np.float32) / np.float32(255.0)
        return np.asarray(self.net.q_values(obs), np.float64)

    def act(self, states, rng=None):
        return np.argmax(self.q(states), axis=1).astype(np.int64)


class TreePolicy:
    """Best mean return in `search`'s statistics for the state key; random if unseen."""

    def __init__(self, search):
        self.search = search

    def act(self, states, rng):
        tr = self.search.tree
        keys = np.ascontiguousarray(self.search.key_fn(states), np.int64)
        out = np.empty(len(keys), np.int64)
        T.greedy_actions(keys, tr.tt_keys, tr.tt_nodes, tr.eta, tr.edge_value_sum, out)
        # Draw for every state, seen or not, so that the rng stream does not depend on
        # what the tree has seen.
        fallback = rng.integers(0, tr.n_actions, len(keys))
        return np.where(out >= 0, out, fallback).astype(np.int64)


class EpsilonGreedy:
    """With probability eps a uniformly random action, else `policy`'s action."""

    def __init__(self, policy, eps: float, n_actions: int):
        self.policy, self.eps, self.n_actions = policy, eps, n_actions

    def act(self, states, rng):
        greedy = self.policy.act(states, rng)
        explore = rng.random(len(states)) < self.eps
        rand = rng.integers(0, self.n_actions, len(states))
        return np.where(explore, rand, greedy).astype(np.int64)
