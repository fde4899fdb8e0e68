"""What a planner's decisions are worth against the two reference planners, decision by
decision (config.eval_disagreement).

`DisagreementProbe` wraps the planner the harness evaluates. At each step of the
evaluation, on the states of the episodes still running, it asks the same question
of one-step lookahead (refdop.agent.reference.OneStepPlanner, with a random stream
of its own, so the planner's draws are untouched) and of the exact optimum
(refdop.exact, where the states can be enumerated), and counts

    differs_onestep   the planner's action is not one-step lookahead's
    differs_optimal   the planner's action is not an optimal one: its Q_n(s, a) is more
                      than OPTIMAL_TOL below max_a Q_n(s, a), n the steps to go

The shares (differ counts / decisions) go to results.jsonl as planner_vs_onestep and
planner_vs_optimal.
"""

from __future__ import annotations

import numpy as np

from refdop.agent.reference import OneStepPlanner
from refdop.seeding import generator

OPTIMAL_TOL = 1e-9  # the exact values' summation orders differ in the last bits


class DisagreementProbe:
    """A planner (refdop.agent.planner's interface) that counts how its wrapped planner's
    actions differ from the reference planners' (module docstring)."""

    def __init__(self, planner, sim, horizon: int, seq: np.random.SeedSequence,
                 finite=None):
        self.planner, self.sim, self.horizon, self.finite = planner, sim, horizon, finite
        self.onestep = OneStepPlanner(sim)
        self._rng = generator(seq)
        self._step = 0
        self.compared = self.differs_onestep = self.differs_optimal = 0

    @property
    def decisions(self) -> int:
        return self.planner.decisions

    @property
    def states_explored(self) -> int:
        return self.planner.states_explored

    @property
    def sim_calls(self) -> int:
        return self.planner.sim_calls

    def act(self, states, rng) -> np.ndarray:
        actions = np.asarray(self.planner.act(states, rng), np.int64)
        running = ~self.sim.terminals(states)
        steps_to_go = self.horizon - self._step % self.horizon
        self._step += 1
        if not running.any():
            return actions
        s, a = np.asarray(states)[running], actions[running]
        self.compared += len(a)
        self.differs_onestep += int((self.onestep.act(s, self._rng) != a).sum())
        if self.finite is not None:
            q = self.finite.q_values(s, steps_to_go)
            worth = q[np.arange(len(a)), a]
            self.differs_optimal += int((worth < q.max(axis=1) - OPTIMAL_TOL).sum())
        return actions

    def shares(self) -> dict[str, float | None]:
        n = max(self.compared, 1)
        return dict(planner_vs_onestep=self.differs_onestep / n,
                    planner_vs_optimal=(self.differs_optimal / n if self.finite is not None
                                        else None))
