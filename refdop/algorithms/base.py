"""The interfaces every algorithm implements, documented here and only here.

refdop.experiment.harness drives an algorithm through one run like this:

    algo = spec.build(sim, config, params, streams, keys)   # refdop.algorithms.AlgoSpec
    for i in 1 .. config.iterations:
        n = algo.collect(i, tick)                # act during training, keep transitions
        algo.update(i)                           # learn from what was collected
        algo.end_iteration(i)                    # fix this iteration's policy pi^i
        evaluate(algo.policy())                  # the greedy policy
        evaluate(algo.planner(i))                # the algorithm acting as a planner
        (after the last: algo.planner(I, d) for each budget d of config.eval_budgets)
        metrics = algo.counters() + evaluation   # one results.jsonl line
    save(algo.checkpoint())

`config` is the shared refdop.config.Config; `params` the algorithm's own parameters
dataclass (its registry entry names the class), or None. An algorithm draws
randomness only from `streams` (sim, search, net_init and minibatch; the evaluation
stream belongs to the harness), so runs are deterministic. Its counters are
cumulative over the run unless named `*_new`.

The search-based algorithms (DOP, Q-CP, vanilla-UCT, random-UCT) are one loop,
Algorithm 1 (refdop.algorithms.dop.Algorithm1), composed of a candidate rule of the
search and a `Learner`: the protocol below is everything the loop asks of what it
learns.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

#: The counters every algorithm reports (None where a counter does not apply).
COUNTERS = ("states_explored", "states_new", "states_generated", "states_generated_new",
            "nodes_expanded", "sim_calls", "candidates_mean", "dataset", "loss", "lam",
            "updates")


@dataclass(frozen=True)
class Keys:
    """State identity for counting explored states: `key_fn` (may add states, e.g. a new
    image representative) and its read-only twin `lookup_fn`, both states [K, ...] ->
    int64 [K]."""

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
        tick: the progress callback (see below).
        dataset: the aggregated data (refdop.agent.dataset.Dataset) where there is one.
    """

    dataset: Any = None
    #: set by the harness before the first iteration: call it inside any long piece of
    #: work (a search call, an update pass) so that progress shows
    tick: Callable[[], None] = staticmethod(lambda: None)

    def __init__(self, sim, config, params, streams, keys: Keys):
        self.sim, self.config, self.params = sim, config, params
        self.streams, self.keys = streams, keys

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

    def planner(self, i: int, descents: int | None = None):
        """The algorithm acting as a planner at iteration i (refdop.agent.planner), with a
        budget of `descents` per decision (None: config.eval_descents), or None when its
        planner is its policy."""
        return None

    @abstractmethod
    def counters(self) -> dict[str, Any]:
        """The values of COUNTERS after the latest iteration (None where one does not apply)."""

    def checkpoint(self):
        """The QNetwork to save after the last iteration, or None."""
        return None

    def q_values(self, states: np.ndarray) -> np.ndarray | None:
        """Q of the latest iteration's policy, float64 [K, A] for states [K, S], for the
        diagnostics against the exact Q (refdop.experiment.diagnostics); None when the
        algorithm has no Q."""
        return None

    def visited_states(self) -> np.ndarray | None:
        """The states its training visited, [n, S] (the diagnostics' "visited" set), or
        None."""
        return None


@dataclass(frozen=True)
class Rollout:
    """The roll-out policy of step (c), as the search kernel runs it: epsilon-greedy on

        'random'  a uniform action (pi^0 = random)
        'q'       argmax_a of the rows `q_fn(states [K, S]) -> float64 [K, A]` returns,
                  lowest index on ties (pi^{i-1} = argmax Q)
        'tree'    the best mean backed-up return of the state in the search's own tree,
                  a uniform action where the state has none (the UCT baselines)
    """

    kind: str
    q_fn: Callable[[np.ndarray], np.ndarray] | None = None

    def __post_init__(self) -> None:
        if self.kind not in ROLLOUT_KINDS or (self.kind == "q") != (self.q_fn is not None):
            raise ValueError(f"a roll-out is 'random', 'tree', or 'q' with a q_fn, got "
                             f"{self.kind!r}")


#: the kinds of `Rollout`
ROLLOUT_KINDS = ("random", "q", "tree")


class Learner(Protocol):
    """The learning half of Algorithm 1: everything the loop (refdop.algorithms.dop.
    Algorithm1) asks of what a search-based algorithm learns. The loop builds it as
    `Learner(sim, config, params, streams, search)`, `search` being the run's
    refdop.search.Search (the UCT baselines read their knowledge from its tree).

    q_fn(states [K, S]) -> float64 [K, A] | None
        Q(s, .) for Eq. 2 and Eq. 3 while iteration i searches (Q_theta; a table for
        Q-CP). Rules that do not read Q ignore it; a learner without Q has None.
    rollout() -> Rollout
        pi^{i-1} as the roll-out policy of step (c), before epsilon.
    aggregate(batch: refdop.search.Transitions) -> None
        Algorithm 1 line 3: D^{0:i} <- D^i U D^{0:i-1}.
    update(i, tick) -> None
        Q_theta.UPDATE(D^{0:i}, alpha, gamma); call tick() inside long work.
    next_policy() -> policy
        Algorithm 1 line 4: pi^i(s) = argmax_a Q(s, a), frozen for iteration i + 1.
    policy() -> policy
        pi^{i-1} during iteration i, pi^i after next_policy().
    planning() -> (q_fn or None, Rollout)
        read-only copies for a planner of iteration i, with caches of their own, so
        that planning never changes training's bits.
    counters() -> dict with 'dataset', 'loss', 'updates' (None where they do not apply)
    checkpoint() -> QNetwork or None
    """

    q_fn: Callable[[np.ndarray], np.ndarray] | None

    def rollout(self) -> Rollout: ...
    def aggregate(self, batch) -> None: ...
    def update(self, i: int, tick: Callable[[], None] | None = None) -> None: ...
    def next_policy(self): ...
    def policy(self): ...
    def planning(self) -> tuple[Callable[[np.ndarray], np.ndarray] | None, Rollout]: ...
    def counters(self) -> dict[str, Any]: ...
    def checkpoint(self): ...
