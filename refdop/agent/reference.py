"""Reference planners: the floor and the ceiling that a planner's reward is read against.

Both follow the planner interface of refdop.agent.planner:

    planner.act(states [K, ...], rng) -> int64 [K]
    planner.decisions, planner.states_explored, planner.sim_calls   (summed over decisions)

    OneStepPlanner   one simulated step per action, the best immediate reward: the
                     cheapest planner that uses the model (A simulator calls a decision)
    OptimalPlanner   the exact finite-horizon optimum (refdop.exact): no planner can
                     have a higher expected evaluation reward on nav or fetch
"""

from __future__ import annotations

import numpy as np

from refdop.errors import RefdopError
from refdop.exact import OptimalPolicy, solve_horizon


class OneStepPlanner:
    """a(s) = argmax_b r(s, b) over one noisy step of every action b (lowest index on ties).

    Each decision draws rng.random((A, 2)), one row of uniforms per action in the
    simulator's layout (noise draw, random action; sim.step_batch_uniforms), so the
    simulator's own noise applies and the rng stream never depends on the states.
    sim_calls: A per decision. states_explored: the distinct keys among the decision
    state and its A next states.
    """

    def __init__(self, sim):
        if not callable(getattr(sim, "step_batch_uniforms", None)):
            raise RefdopError(f"OneStepPlanner needs a simulator with step_batch_uniforms; "
                              f"{sim.name} has none")
        self.sim = sim
        self.decisions = self.states_explored = self.sim_calls = 0

    def act(self, states, rng) -> np.ndarray:
        states = np.asarray(states)
        K, A = len(states), self.sim.n_actions
        if K == 0:
            return np.empty(0, np.int64)
        u = np.concatenate([rng.random((A, 2)) for _ in range(K)])  # decision by decision
        nxt, r, _ = self.sim.step_batch_uniforms(np.repeat(states, A, axis=0),
                                                 np.tile(np.arange(A, dtype=np.int64), K), u)
        keys = np.concatenate([np.asarray(self.sim.keys(states), np.int64)[:, None],
                               np.asarray(self.sim.keys(nxt), np.int64).reshape(K, A)], axis=1)
        keys.sort(axis=1)
        self.decisions += K
        self.sim_calls += K * A
        self.states_explored += int(K + (keys[:, 1:] != keys[:, :-1]).sum())
        return np.argmax(r.reshape(K, A), axis=1).astype(np.int64)


class OptimalPlanner:
    """The exact finite-horizon optimum of `sim` over `horizon` steps, as a planner.

    It acts by refdop.exact.OptimalPolicy (the steps to go come from its call count, one
    call per evaluation step), so it is meant for evaluations of exactly `horizon` steps:
    refdop.experiment.evaluate with eval_horizon = horizon. Counters as OptimalPolicy's:
    sim_calls 0, states_explored 1 per decision (the one table row it reads).
    RefdopError for a simulator whose states cannot be enumerated (handover).
    """

    def __init__(self, sim, horizon: int = 20):
        self.sim = sim
        self.policy = OptimalPolicy(solve_horizon(sim, horizon))

    @property
    def decisions(self) -> int:
        return self.policy.decisions

    @property
    def states_explored(self) -> int:
        return self.policy.states_explored

    @property
    def sim_calls(self) -> int:
        return self.policy.sim_calls

    def reset(self) -> None:
        """Start a new evaluation: H steps to go at the next call."""
        self.policy.reset()

    def act(self, states, rng=None) -> np.ndarray:
        return self.policy.act(states, rng)
