"""The interface every algorithm implements, documented here and only here.

refdop.experiment.harness drives an algorithm through one run like this:

    algo = Cls(sim, config, streams, keys)      # streams: refdop.seeding.Streams
    for i in 1 .. config.iterations:
        n = algo.collect(i, tick)                # act during training, keep transitions
        algo.update(i)                           # learn from what was collected
        algo.end_iteration(i)                    # fix this iteration's policy pi^i
        evaluate(algo.policy())                  # the greedy policy
        evaluate(algo.planner(i))                # the algorithm acting as a planner
        metrics = algo.counters() + evaluation   # one results.jsonl line
    save(algo.checkpoint())

An algorithm draws randomness only from `streams` (sim, search, net_init and
minibatch; the evaluation stream belongs to the harness), so runs are
deterministic. Its counters are cumulative over the run unless named `*_new`.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

#: The counters every algorithm reports (None where a counter does not apply).
COUNTERS = ("states_explored", "states_new", "states_generated", "states_generated_new",
            "nodes_expanded", "sim_calls", "candidates_mean", "dataset", "loss", "lam",
            "updates")


@dataclass(frozen=True)
class Keys:
    """State identity: `key_fn` (may add states, e.g. a new image representative) and its
    read-only twin `lookup_fn`, both states [K, ...] -> int64 [K]."""

    key_fn: Callable[[np.ndarray], np.ndarray]
    lookup_fn: Callable[[np.ndarray], np.ndarray]


def state_keys(sim, config) -> Keys:
    """State identity of config.key: the exact key, or Sec. 3.2's image comparison (a new
    ImageKeyer, so that two callers never share representatives)."""
    if config.key == "image":
        from refdop.search import ImageKeyer

        keyer = ImageKeyer(sim.observe_u8, config.xi)
        return Keys(keyer.keys, keyer.lookup)
    return Keys(sim.keys, sim.keys)


class Algorithm(ABC):
    """One algorithm of the comparison (see the module docstring for the life cycle).

    Attributes:
        checkpoints: whether `checkpoint()` returns a network that the sweep saves.
        tick: the progress callback (see below).
        dataset: the aggregated data (refdop.agent.dataset.Dataset) where there is one, else None.
    """

    checkpoints: ClassVar[bool] = False
    dataset: Any = None
    #: set by the harness before the first iteration: call it inside any long piece of
    #: work (a search call, an update pass) so that progress shows
    tick: Callable[[], None] = staticmethod(lambda: None)

    def __init__(self, sim, config, streams, keys: Keys):
        self.sim, self.config, self.streams, self.keys = sim, config, streams, keys

    @abstractmethod
    def collect(self, i: int, tick: Callable[[], None]) -> int:
        """Iteration i's training interaction with the simulator. Call `tick()` after each
        unit of work (a search call, an episode) so that progress shows. Returns the
        number of transitions collected."""

    @abstractmethod
    def update(self, i: int) -> None:
        """Learn from the data collected so far (a no-op for algorithms that do not learn)."""

    def end_iteration(self, i: int) -> None:  # noqa: B027 (optional hook)
        """Fix the policy of iteration i (after `update`); nothing to do by default."""

    @abstractmethod
    def policy(self):
        """The greedy policy of the latest iteration: `act(states [K, ...], rng) -> int64 [K]`."""

    def planner(self, i: int):
        """The algorithm acting as a planner at iteration i (refdop.agent.planner), or None when
        its planner is its policy."""
        return None

    @abstractmethod
    def counters(self) -> dict[str, Any]:
        """The values of COUNTERS after the latest iteration (None where one does not apply)."""

    def checkpoint(self):
        """The QNetwork to save after the last iteration, or None."""
        return None
