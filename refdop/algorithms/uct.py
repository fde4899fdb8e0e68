"""The UCT baselines' learner (Sec. 4): their knowledge is the search tree itself.

vanilla-UCT and random-UCT run Algorithm 1 (refdop.algorithms.dop.Algorithm1) with the
candidate rules 'all' (every action of a node) and 'one-random' (one uniformly random
action per visit), and this learner: no network, no dataset. Their policy is the best
mean backed-up return in the persistent tree statistics, with a seeded random action
where a state is unseen (refdop.agent.policy.TreePolicy), so lines 3-4 of Algorithm 1
only count transitions.
"""

from __future__ import annotations

from refdop.agent.policy import TreePolicy
from refdop.algorithms.base import Rollout


class TreeLearner:
    """The Learner (refdop.algorithms.base) of a UCT baseline."""

    q_fn = None  # the baselines never read a Q function

    def __init__(self, sim, config, params, streams, search):
        self._policy = TreePolicy(search)

    def rollout(self) -> Rollout:
        return Rollout("tree")

    def aggregate(self, batch) -> None:
        pass

    def update(self, i: int, tick=None) -> None:
        pass

    def next_policy(self):
        return self._policy

    def policy(self):
        return self._policy

    def planning(self):
        """(no Q, the tree roll-out): the planner reads the training tree, read only."""
        return None, Rollout("tree")

    def counters(self) -> dict:
        return dict(dataset=None, loss=None, updates=None)

    def checkpoint(self):
        return None
