"""Q-CP: the tabular Q-learning update by hand, DOP's search unchanged on the same Q,
and runs through the harness."""

import types

import numpy as np
import pytest

from refdop import algorithms
from refdop import config as cfg
from refdop.agent.policy import RandomPolicy
from refdop.algorithms import qcp
from refdop.algorithms.base import Keys
from refdop.experiment.harness import run_algorithm
from refdop.search import QRows, Search, SearchParams, Transitions
from refdop.seeding import make_streams
from sims.nav import Nav

TINY = cfg.with_overrides(cfg.preset("nav"), [
    "iterations=2", "T=2", "eval_episodes=3", "eval_horizon=3", "eval_descents=2"])



def _hand_case():
    """Q over 3 states x 2 actions; (0, a0, r 0.3) -> 1 and (1, a1, r 1) -> 2, terminal
    with the absorbing y_T = 1 / (1 - 0.8) = 5."""
    q = np.array([[0.5, 0.2], [0.1, 0.4], [0.0, 0.0]])
    arrays = (np.array([0, 1]), np.array([0, 1]), np.array([0.3, 1.0]), np.array([1, 2]),
              np.array([False, True]), np.array([0.0, 5.0]))
    return q, arrays


@pytest.mark.parametrize("kernel", [qcp.q_learning_pass, qcp.q_learning_pass.py_func])
def test_tabular_update_by_hand(kernel):
    """Q(s, a) += alpha (r + gamma max Q(s') - Q(s, a)), alpha 0.15, gamma 0.8."""
    q, arrays = _hand_case()
    loss = kernel(q, *arrays, np.array([0, 1]), 0.15, 0.8)
    # delta_0 = 0.3 + 0.8 * max(0.1, 0.4) - 0.5 = 0.12; delta_1 = 5 - 0.4 = 4.6
    assert q[0, 0] == pytest.approx(0.5 + 0.15 * 0.12) and q[1, 1] == pytest.approx(1.09)
    assert loss == pytest.approx(0.5 * (0.12**2 + 4.6**2))
    assert (q[0, 1], q[1, 0]) == (0.2, 0.1) and not q[2].any()
    # the other order: Q(1, 1) = 1.09 first, then delta_0 = 0.3 + 0.8 * 1.09 - 0.5
    q, arrays = _hand_case()
    kernel(q, *arrays, np.array([1, 0]), 0.15, 0.8)
    assert q[0, 0] == pytest.approx(0.5 + 0.15 * (0.3 + 0.8 * 1.09 - 0.5))


def _transitions(sim, rng, n):
    """n one-step transitions from random nav states, the last one entering the goal."""
    s = np.stack([sim.reset(rng) for _ in range(n)])
    a = rng.integers(0, sim.n_actions, n)
    s[-1, :3] = s[-1, 3:]
    s[-1, 0] = s[-1, 3] - 1  # robot 0 one cell left of its target (15): 'right' solves it
    a[-1] = 3
    s2, r, t = sim.step_batch(s, a, rng)
    assert t[-1] and not t[:-1].any()
    return Transitions(s, a, r, s2, t)


@pytest.mark.parametrize("terminal", ["absorbing", "mask"])
def test_update_is_q_learning_in_a_seeded_order(terminal):
    sim = Nav(noise=0.0)
    c = cfg.Config(terminal=terminal, passes=2)
    learner = qcp.QCPLearner(sim, c, qcp.QCPParams(qcp_q0=0.25), make_streams(3), _keys(sim))
    batch = _transitions(sim, np.random.default_rng(0), 12)
    learner.aggregate(batch)
    assert learner.dataset_size() == 12
    assert np.all(learner.q_fn(batch.states) == 0.25)  # aggregated, not updated yet: q0
    learner.update(1)
    # the same passes by hand: a dict of rows, the minibatch stream's permutations
    table: dict[int, np.ndarray] = {}
    ks, ks2 = sim.keys(batch.states), sim.keys(batch.next_states)
    rng = make_streams(3).minibatch
    for _ in range(2):
        for j in rng.permutation(12):
            q = table.setdefault(int(ks[j]), np.full(sim.n_actions, 0.25))
            q2 = table.setdefault(int(ks2[j]), np.full(sim.n_actions, 0.25))
            r = batch.rewards[j]
            y = (r / (1 - c.gamma) if terminal == "absorbing" else r) if batch.terminals[j] \
                else r + c.gamma * q2.max()
            q[batch.actions[j]] += learner.params.qcp_alpha * (y - q[batch.actions[j]])
    assert np.array_equal(learner.q_fn(batch.states), np.stack([table[int(k)] for k in ks]))
    assert learner.updates == 24 and learner.loss > 0


def test_unseen_states_take_q0_and_policies_are_frozen():
    sim = Nav()
    c = cfg.Config()
    learner = qcp.QCPLearner(sim, c, qcp.QCPParams(qcp_q0=-0.5), make_streams(0), _keys(sim))
    assert isinstance(learner.previous, RandomPolicy)  # pi^0 = uniform random
    batch = _transitions(sim, np.random.default_rng(1), 6)
    unseen = np.stack([sim.reset(np.random.default_rng(9)) for _ in range(2)])
    assert np.all(learner.q_fn(unseen) == -0.5)
    learner.aggregate(batch)
    learner.update(1)
    pi1 = learner.next_policy()
    q1 = pi1.q(batch.states)
    assert np.array_equal(pi1.act(batch.states), np.argmax(q1, axis=1))
    plan_q, plan_rollout = learner.planning()
    learner.aggregate(batch)
    learner.update(2)  # moves the live table, not pi^1 nor the planner's copy
    assert not np.array_equal(learner.q_fn(batch.states), q1)
    assert np.array_equal(pi1.q(batch.states), q1) and np.array_equal(plan_q(batch.states), q1)
    assert plan_rollout.kind == "q" and np.array_equal(plan_rollout.q_fn(batch.states), q1)
    assert learner.rollout().kind == "q"  # pi^1 greedy in its frozen table
    greedy = qcp.QCPLearner(sim, cfg.Config(pi0="greedy"), qcp.QCPParams(), make_streams(0),
                            _keys(sim))
    assert np.array_equal(greedy.previous.act(unseen), [0, 0])  # all q0: lowest index


def test_search_gets_the_same_admissible_sets_as_dop_on_the_same_q():
    """Q-CP's search is DOP's Search with the admissible rule; fed the same Q values (its
    table, and a plain dict of the same rows), both build the same trees."""
    sim = Nav(noise=0.0)
    c = cfg.preset("nav")
    algo = algorithms.get("qcp").build(sim, c, qcp.QCPParams(), make_streams(0),
                                       Keys(sim.keys, sim.keys))
    assert type(algo.search) is Search and algo.search.rule == "admissible"
    learner = algo.learner
    rng = np.random.default_rng(2)
    for _ in range(3):  # a table with learned rows
        learner.aggregate(_transitions(sim, rng, 10))
        learner.update(1)
    rows = {k: learner.table.values[r].copy() for k, r in learner.table.index.items()}
    assert len(rows) > 10 and any(np.ptp(v) > 0 for v in rows.values())

    def same_q(states):
        return np.stack([rows.get(int(k), np.full(sim.n_actions, learner.params.qcp_q0))
                         for k in sim.keys(states)])

    dop = Search(sim, "admissible", SearchParams.from_config(c), sim.keys, sim.keys)
    q_a = QRows(learner.q_fn, sim.n_actions, sim)
    q_b = QRows(same_q, sim.n_actions, sim)
    starts = list(_transitions(sim, np.random.default_rng(5), 4).states)
    starts += [s for s in _transitions(sim, np.random.default_rng(2), 10).states[:3]]
    for k, s in enumerate(starts):  # seen and unseen start states
        a = algo.search.run(s, 0.6, np.random.default_rng(k), q=q_a, rollout="q")
        b = dop.run(s, 0.6, np.random.default_rng(k), q=q_b, rollout="q")
        assert np.array_equal(a.executed.actions, b.executed.actions)
    ta, tb = algo.search.tree.arrays(), dop.tree.arrays()
    assert ta.keys() == tb.keys()
    for name in ta:
        assert np.array_equal(ta[name], tb[name], equal_nan=ta[name].dtype.kind == "f"), name
    assert algo.search.candidates_mean() == dop.candidates_mean() < sim.n_actions


@pytest.fixture(scope="module")
def history():
    return run_algorithm(Nav(), TINY, seed=1, algo="qcp")


def _metrics(h):
    return [dict(r.metrics) for r in h.records]


def test_runs_through_the_harness_and_counts(history):
    m = _metrics(history)
    per_iter = [r["transitions"] for r in m]
    assert [r["dataset"] for r in m] == list(np.cumsum(per_iter)) and per_iter[0] > 0
    passes = history.config.passes  # one tabular update per transition per pass
    assert [r["updates"] for r in m] == list(passes * np.cumsum([r["dataset"] for r in m]))
    assert all(r["loss"] > 0 and r["sim_calls"] > 0 for r in m)
    assert m[0]["lam"] == 0.5 and m[1]["lam"] == 0.55
    assert history.net is None and history.dataset is None and not algorithms.get("qcp").learns


def test_deterministic_under_a_seed(history):
    again = run_algorithm(Nav(), TINY, seed=1, algo="qcp")
    assert _metrics(again) == _metrics(history)
    a, b = again.algorithm.learner.table, history.algorithm.learner.table
    assert a.index == b.index and np.array_equal(a.values, b.values)
    other = run_algorithm(Nav(), TINY, seed=2, algo="qcp")
    assert _metrics(other) != _metrics(history)


def test_planner_leaves_the_table_untouched(history):
    algo = history.algorithm
    table = algo.learner.table
    index, values = dict(table.index), table.values.copy()
    sim = Nav()
    states = np.stack([sim.reset(np.random.default_rng(k)) for k in range(2)])
    planner = algo.planner(2)
    planner.act(states, np.random.default_rng(0))
    assert table.index == index and np.array_equal(table.values, values)
    assert planner.decisions == 2 and planner.sim_calls > 0


def _keys(sim):
    """What QCPLearner reads of the run's search: its state identity."""
    return types.SimpleNamespace(key_fn=sim.keys, lookup_fn=sim.keys)
