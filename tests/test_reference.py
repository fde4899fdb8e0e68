"""refdop.agent.reference: the one-step lookahead and the exact optimum as planners, on the
evaluation's own episodes (refdop.experiment.evaluate)."""

import numpy as np
import pytest

import sims
from refdop import exact
from refdop.agent.policy import RandomPolicy
from refdop.agent.reference import OneStepPlanner, OptimalPlanner
from refdop.errors import RefdopError
from refdop.experiment.evaluate import evaluate
from refdop.seeding import make_streams


class TableGreedy:
    """pi(s) = argmax_a q[s, a] for a table q [n, A] over the exact solver's states."""

    def __init__(self, table, q):
        self.table, self.q = table, q

    def act(self, states, rng=None):
        return np.argmax(self.q[self.table.index(states)], axis=1).astype(np.int64)


def rewards(sim, seed, actors):
    ev = make_streams(seed).evaluation
    return {name: evaluate(sim, p, 20, 20, ev, kind)["reward"] for name, (p, kind) in
            actors.items()}


@pytest.mark.parametrize("task, seed", [("nav", 300), ("fetch", 300), ("fetch", 301)])
def test_optimum_is_at_least_every_other_actor(task, seed):
    sim = sims.make(task)
    table = exact.transitions(sim)
    random_q = np.random.default_rng(seed).normal(size=(table.n_states, table.n_actions))
    r = rewards(sim, seed, dict(optimal=(OptimalPlanner(sim), "planner"),
                                one_step=(OneStepPlanner(sim), "planner"),
                                random=(RandomPolicy(sim.n_actions), "policy"),
                                greedy_random_q=(TableGreedy(table, random_q), "policy")))
    assert r["optimal"] >= max(r["one_step"], r["random"], r["greedy_random_q"])
    assert r["optimal"] <= 20.0  # rewards are in [0, 1]


@pytest.mark.parametrize("seed", [200, 201, 202])
def test_one_step_lookahead_on_nav(seed):
    sim = sims.make("nav")
    r = rewards(sim, seed, dict(optimal=(OptimalPlanner(sim), "planner"),
                                one_step=(OneStepPlanner(sim), "planner"),
                                random=(RandomPolicy(sim.n_actions), "policy")))
    assert r["random"] < r["one_step"] <= r["optimal"]


def test_one_step_without_noise_takes_the_best_immediate_reward():
    sim = sims.make("nav", noise=0.0)
    table = exact.transitions(sim)
    states = table.states[::17]
    planner = OneStepPlanner(sim)
    got = planner.act(states, np.random.default_rng(0))
    idx = table.index(states)
    assert np.array_equal(got, np.argmax(table.reward[idx], axis=1))
    distinct = [len(set(table.next[i].tolist()) | {i}) for i in idx]
    assert planner.states_explored == sum(distinct)
    assert planner.sim_calls == len(states) * 125 and planner.decisions == len(states)


@pytest.mark.parametrize("task", ["nav", "fetch"])
def test_one_step_steps_with_the_simulators_noise_one_block_per_decision(task):
    sim = sims.make(task, noise=0.5)  # half of the steps take a random action
    states = sim.start_states()[::997][:40]
    K, A = len(states), sim.n_actions
    rng, ref = np.random.default_rng(3), np.random.default_rng(3)
    got = OneStepPlanner(sim).act(states, rng)
    u = np.stack([ref.random((A, 2)) for _ in range(K)])  # decision k: block k
    assert rng.random() == ref.random()
    for k in range(K):
        _, r, _ = sim.step_batch_uniforms(np.repeat(states[k:k + 1], A, 0), np.arange(A), u[k])
        assert got[k] == np.argmax(r)
    u_free = np.zeros((A, 2))
    u_free[:, 0] = 1.0  # every intended action: what a planner that ignored the noise sees
    noise_free = [np.argmax(sim.step_batch_uniforms(np.repeat(s[None], A, 0), np.arange(A),
                                                    u_free)[1]) for s in states]
    assert (got != noise_free).any()


def test_optimal_planner_counters_and_repeated_evaluations():
    sim = sims.make("fetch")
    planner = OptimalPlanner(sim, horizon=20)
    ev = make_streams(9).evaluation
    first = evaluate(sim, planner, 7, 20, ev, "planner")
    second = evaluate(sim, planner, 7, 20, ev, "planner")  # the step count wraps
    assert first == second
    assert planner.decisions == planner.states_explored == 2 * 7 * 20
    assert planner.sim_calls == 0
    planner.act(sim.start_states()[:2])
    planner.reset()
    assert planner.policy.steps_to_go == 20


def test_handover_cannot_be_solved():
    with pytest.raises(RefdopError, match=r"^handover's state cannot be enumerated: "):
        OptimalPlanner(sims.make("handover"))


def test_errors_are_one_clear_line():
    class NoModel:
        name, n_actions = "stub", 2

    with pytest.raises(RefdopError, match="OneStepPlanner needs a simulator with "
                                          "step_batch_uniforms; stub has none"):
        OneStepPlanner(NoModel())
    with pytest.raises(RefdopError, match="horizon must be an integer >= 1, got 0"):
        OptimalPlanner(sims.make("nav"), horizon=0)
