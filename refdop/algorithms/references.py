"""Reference planners and a diagnostic: what the paper's algorithms are measured against.

None of these is a baseline of the paper; the registry marks them ('reference',
'diagnostic') and no claim is judged on them.

    one-step     OneStep: no training; it plans by stepping every action once with the
                 simulator's noise and taking the best immediate reward
                 (refdop.agent.reference.OneStepPlanner): the cheapest planner that uses
                 the model, A simulator calls a decision
    optimal      Optimal: no training; it acts by the exact finite-horizon values of the
                 evaluation (refdop.exact): no planner has a higher expected evaluation
                 reward (nav and fetch, whose states can be enumerated)
    dop-exact-q  Algorithm 1 with the admissible rule and ExactLearner: DOP's unchanged
                 search with Q*_gamma (refdop.exact.solve_q_star) in place of Q_theta,
                 learning nothing. It separates DOP's two halves: if it plans better than
                 vanilla-UCT where DOP does not, the learning is at fault; if it does not,
                 the search or its budget is.
"""

from __future__ import annotations

from refdop.agent.policy import RandomPolicy
from refdop.agent.reference import OneStepPlanner, OptimalPlanner
from refdop.algorithms.base import COUNTERS, Algorithm, Rollout


class _NoTraining(Algorithm):
    """A planner that needs no training: every iteration evaluates the same planner."""

    def collect(self, i, tick):
        return 0

    def update(self, i):
        pass

    def counters(self):
        return {k: None for k in COUNTERS} | dict(states_explored=0, states_new=0,
                                                  sim_calls=0)


class OneStep(_NoTraining):
    """One-step lookahead on the simulator (module docstring)."""

    def policy(self):
        return OneStepPlanner(self.sim)

    def planner(self, i, descents=None):
        return OneStepPlanner(self.sim)


class Optimal(_NoTraining):
    """The exact optimum of the evaluation (module docstring)."""

    def policy(self):
        return OptimalPlanner(self.sim, self.config.eval_horizon)

    def planner(self, i, descents=None):
        return OptimalPlanner(self.sim, self.config.eval_horizon)


class ExactLearner:
    """The Learner (refdop.algorithms.base) of dop-exact-q: Q is Q*_gamma, fixed.

    pi^0 follows config.pi0 as DOP's does; from iteration 2 on, pi^{i-1} = argmax Q*
    (lowest index on ties), so the run is DOP's with Q_theta replaced by Q*_gamma and
    UPDATE a no-op.
    """

    def __init__(self, sim, config, params, streams, search):
        from refdop.exact import solve_q_star

        self.sim, self.config = sim, config
        self.q_star = solve_q_star(sim, config.gamma, config.terminal)
        self._greedy = _GreedyRows(self.q_star.rows)
        self._policy = (RandomPolicy(sim.n_actions) if config.pi0 == "random"
                        else self._greedy)

    def q_fn(self, states):
        """Q*_gamma(s, .) for states [K, S] -> float64 [K, A]."""
        return self.q_star.rows(states)

    def rollout(self) -> Rollout:
        if isinstance(self._policy, RandomPolicy):
            return Rollout("random")
        return Rollout("q", self.q_fn)

    def aggregate(self, batch) -> None:
        pass

    def update(self, i: int, tick=None) -> None:
        pass

    def next_policy(self):
        self._policy = self._greedy
        return self._policy

    def policy(self):
        return self._policy

    def planning(self):
        return self.q_fn, Rollout("q", self.q_fn)

    def counters(self) -> dict:
        return dict(dataset=None, loss=None, updates=None)

    def checkpoint(self):
        return None


class _GreedyRows:
    """pi(s) = argmax_a q_fn(s)[a], lowest index on ties."""

    def __init__(self, q_fn):
        self.q_fn = q_fn

    def q(self, states):
        return self.q_fn(states)

    def act(self, states, rng=None):
        return self.q_fn(states).argmax(axis=1).astype("int64")
