"""The UCT baselines of Sec. 4: vanilla-UCT and random-UCT.

They run DOP's loop (refdop.algorithms.dop.DOP.collect) and the same search code with another
candidate rule (refdop.search.uct.RULES), and no network: vanilla-UCT expands every
action of a node, random-UCT one uniformly random action per visit. Their policy is
the best mean backed-up return in the persistent tree statistics, with a seeded
random action where a state is unseen (refdop.agent.policy.TreePolicy). They learn
nothing else, so lines 3-4 of Algorithm 1 only count transitions.
"""

from __future__ import annotations

from refdop.agent.policy import TreePolicy
from refdop.algorithms.dop import DOP


class TreeLearner:
    """The 'learner' of a UCT baseline: its knowledge is the search tree itself."""

    q_fn = None  # the baselines never read a Q function
    loss = None
    updates = None

    def __init__(self, search):
        self.previous = TreePolicy(search)

    def aggregate(self, batch) -> None:
        pass

    def dataset_size(self) -> None:
        return None  # the baselines keep no dataset

    def update(self, i: int, tick=None) -> None:
        pass

    def next_policy(self):
        return self.previous

    def planning_copy(self):
        """(no Q, the tree policy): TreePolicy only reads the training tree."""
        return None, self.previous


class VanillaUCT(DOP):
    """Standard UCT: every action is expanded at every node (Sec. 4)."""

    checkpoints = False
    rule = "all"

    def make_learner(self):
        return TreeLearner(self.search)


class RandomUCT(VanillaUCT):
    """Random-UCT: 'at each step of the Monte-Carlo search one action is randomly
    expanded' (Sec. 4)."""

    rule = "one-random"
