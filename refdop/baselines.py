"""The UCT baselines of Sec. 4: vanilla-UCT and random-UCT.

They run through the same loop as DOP (`refdop.dop.iterate_run`) and the same
search code (`refdop.search.uct`, variants 'vanilla-uct' and 'random-uct'), with
no network: their policy is the best mean backed-up return in the persistent
tree statistics, with a seeded random action where a state is unseen
(`refdop.policy.TreePolicy`). They learn nothing else, so lines 3-4 of
Algorithm 1 only count transitions, and the policy reads the live statistics.
"""

from __future__ import annotations

from refdop.policy import TreePolicy


class UCTLearner:
    """The 'learner' of a UCT baseline: its knowledge is the search tree itself."""

    def __init__(self, search):
        self.search = search
        self.previous = TreePolicy(search)
        self.loss = None
        self._n = 0

    q_fn = None  # the baselines never read Q_theta

    def aggregate(self, batch) -> None:
        self._n += len(batch)

    def dataset_size(self) -> None:
        return None  # the baselines keep no dataset

    def update(self, i: int) -> None:
        pass

    def next_policy(self):
        return self.previous
