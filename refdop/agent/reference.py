"""Reference planners: the floor and the ceiling that a planner's reward is read against.

Both follow the planner interface of refdop.agent.planner:

    planner.act(states [K, ...], rng) -> int64 [K]
    planner.decisions, planner.states_explored, planner.sim_calls   (summed over decisions)

    OneStepPlanner   one simulated step per action, the best immediate reward: the
                     cheapest planner that uses the model (A simulator calls a decision)
    OptimalPlanner   the exact finite-horizon optimum (refdop.exact): no planner can
                     have a higher expected evaluation reward on nav or fetch

and OptimalPolicy, the optimum as a policy, by which OptimalPlanner acts and the
harness scores each iteration's ceiling.
"""

from __future__ import annotations

import numpy as np

from refdop.errors import RefdopError
from refdop.exact import FiniteHorizon, solve_horizon


class OptimalPolicy:
    """Acts by the finite-horizon optimum: the action of V_n, n = the steps to go.

    refdop.experiment.evaluate calls `act` once per step for all episodes, so the k-th
    call (k = 0, 1, ...) has H - (k mod H) steps to go: the count wraps every H calls, so
    one object serves several evaluations of H steps (`reset()` restarts it). States
    already terminal get V_n's action too (any action is right there). Planner counters
    (refdop.agent.planner): decisions; sim_calls 0 (it never simulates); states_explored
    1 per decision, the one table row it reads (the offline solve's table.n_states are
    not counted per decision).
    """

    def __init__(self, finite: FiniteHorizon):
        self.finite = finite
        self.calls = self.decisions = self.states_explored = self.sim_calls = 0

    @property
    def steps_to_go(self) -> int:
        return self.finite.horizon - self.calls % self.finite.horizon

    def reset(self) -> None:
        self.calls = 0

    def act(self, states, rng=None) -> np.ndarray:
        """states [K, S] -> int64 [K]; draws nothing from rng."""
        actions = self.finite.actions(states, self.steps_to_go)
        self.calls += 1
        self.decisions += len(actions)
        self.states_explored += len(actions)
        return actions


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

    It acts by OptimalPolicy (the steps to go come from its call count, one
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
