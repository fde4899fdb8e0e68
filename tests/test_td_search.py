"""TD-search (Silver, Sutton & Mueller 2012): Sarsa(lambda) by hand, convergence on a
chain, the binary features, the budget rule, and runs through the harness."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from toysims import Chain

from refdop import algorithms
from refdop import config as cfg
from refdop.algorithms import features as F
from refdop.algorithms import td_search as td
from refdop.algorithms.base import Keys
from refdop.errors import RefdopError
from refdop.experiment.harness import run_algorithm
from refdop.seeding import make_streams
from sims.nav import Nav

HERE = os.path.dirname(__file__)
TINY = cfg.with_overrides(cfg.preset("nav"), [
    "iterations=2", "T=2", "eval_episodes=3", "eval_horizon=3", "eval_descents=2"])
TINY_PARAMS = td.TDParams(td_episodes=2)



def _step(w, e, rows, n_rows, s, a, r, s2, terminal, y, gamma=0.8, lam=0.5, alpha=0.1):
    one = np.zeros(1, np.int64)
    idx2, q2 = np.empty(1, np.int64), np.empty(w.shape[0])
    return td.sarsa_step(w, e, rows, n_rows, np.array([s]), a, r, np.array([s2]), terminal, y,
                         one, one, idx2, q2, alpha, gamma, lam, 0.0, 0.5, 0.5)


def test_td_error_and_traces_by_hand_on_a_3_state_chain():
    """0 -a=0, r=0.3-> 1 -a=1, r=1-> 2 (terminal, 'mask': y_T = r), phi = one-hot of s,
    gamma 0.8, lambda 0.5, alpha 0.1, greedy."""
    w = np.array([[0.5, 0.2, 0.0], [0.1, 0.4, 0.0]])
    e, rows = np.zeros_like(w), np.zeros(2, np.int64)
    # Q(1, .) = (0.2, 0.4): a' = 1; delta = 0.3 + 0.8 * 0.4 - 0.5 = 0.12; e = phi(0, 0)
    a2, delta, n = _step(w, e, rows, 0, 0, 0, 0.3, 1, False, 0.0)
    assert (a2, n) == (1, 1) and delta == pytest.approx(0.12)
    assert np.allclose(e, [[1, 0, 0], [0, 0, 0]])
    assert np.allclose(w, [[0.5 + 0.1 * 0.12, 0.2, 0], [0.1, 0.4, 0]])
    # terminal: delta = 1 - Q(1, 1) = 0.6; e = 0.4 e + phi(1, 1)
    a2, delta, n = _step(w, e, rows, n, 1, 1, 1.0, 2, True, 1.0)
    assert (a2, n) == (-1, 2) and delta == pytest.approx(0.6)
    assert np.allclose(e, [[0.4, 0, 0], [0, 1, 0]])
    assert np.allclose(w, [[0.512 + 0.1 * 0.6 * 0.4, 0.2, 0], [0.1, 0.4 + 0.06, 0]])


@pytest.mark.parametrize("terminal, w00, w11", [("mask", 0.536, 0.46), ("absorbing", 0.696, 0.86)])
def test_one_episode_by_hand(terminal, w00, w11):
    """The same chain through SarsaLambda.episode: absorbing y_T = 1 / (1 - 0.8) = 5, so
    delta_2 = 4.6, w[0, 0] = 0.512 + 0.1 * 4.6 * 0.4 and w[1, 1] = 0.4 + 0.46."""
    sim = Chain([0.3, 1.0], n_actions=2)
    c = cfg.Config(gamma=0.8, terminal=terminal)
    p = td.TDParams(td_lambda=0.5, td_alpha=0.1, td_eps=0.0)
    w = np.array([[0.5, 0.2, 0.0], [0.1, 0.4, 0.0]])
    search = td.SarsaLambda(sim, F.features_for(sim), w, c, p)
    visited, n, total = search.episode(np.zeros(1, np.int64), np.random.default_rng(0))
    assert n == 2 and visited[:, 0].tolist() == [0, 1, 2]
    assert np.allclose(w, [[w00, 0.2, 0], [0.1, w11, 0]])
    assert total == pytest.approx(0.12 + (0.6 if terminal == "mask" else 4.6))
    assert not search.e.any()  # cleared for the next episode


@pytest.mark.parametrize("terminal", ["mask", "absorbing"])
def test_values_converge_to_the_discounted_returns(terminal):
    """Q(k) = r_k + gamma Q(k+1) along a deterministic chain, Q(last) = y_T(r)."""
    rewards, gamma = [0.2, 0.4, 0.6, 1.0], 0.8
    c = cfg.Config(gamma=gamma, T=3, terminal=terminal, noise=0.0)
    sim = Chain(rewards)
    algo = td.TDSearch(sim, c, td.TDParams(td_episodes=40), make_streams(0),
                       Keys(sim.keys, sim.keys))
    for i in range(1, 9):
        algo.collect(i, lambda: None)
    true = [float(np.asarray(rewards[-1] / (1 - gamma) if terminal == "absorbing"
                             else rewards[-1]))]
    for r in rewards[-2::-1]:
        true.insert(0, r + gamma * true[0])
    states = np.arange(len(rewards))[:, None]
    assert np.allclose(td.LinearQPolicy(algo.w, algo.features).q(states)[:, 0], true,
                       atol=1e-6)
    assert algo.loss < 1e-6  # the TD errors vanish at the fixed point


def test_epsilon_greedy_draws():
    q = np.array([0.0, 2.0, 1.0, 2.0])
    assert td.epsilon_greedy(q, 0.1, 0.5, 0.2) == 1  # greedy, first of the two maximisers
    assert td.epsilon_greedy(q, 0.1, 0.5, 0.7) == 3  # ... second
    assert td.epsilon_greedy(q, 0.1, 0.05, 0.1) == 0  # explore: floor(0.1 * 4)
    assert td.epsilon_greedy(q, 0.1, 0.05, 0.999) == 3


def test_jitted_and_py_func_kernels_agree_exactly():
    rng = np.random.default_rng(4)
    sim = Nav()
    f = F.features_for(sim)
    states = np.stack([sim.reset(rng) for _ in range(6)])
    w0, out = rng.standard_normal((125, f.n_features)), []
    for step in (td.sarsa_step, td.sarsa_step.py_func):
        w = w0.copy()
        e, rows, n_rows = np.zeros_like(w), np.zeros(125, np.int64), 0
        idx, idx2, q2 = np.empty(3, np.int64), np.empty(3, np.int64), np.empty(125)
        td.phi_into(states[0], f.columns, f.offsets, idx)
        a, deltas = 7, []
        for k in range(1, len(states)):
            a, d, n_rows = step(w, e, rows, n_rows, idx, a, 0.3 * k, states[k], k == 5, 2.0,
                                f.columns, f.offsets, idx2, q2, 0.05, 0.8, 0.7, 0.3,
                                0.1 * k, 0.17 * k)
            deltas.append(d)
            idx, idx2 = idx2, idx
        out.append((w, e, deltas))
    assert np.array_equal(out[0][0], out[1][0]) and np.array_equal(out[0][1], out[1][1])
    assert out[0][2] == out[1][2] and not np.array_equal(out[0][0], w0)
    for fn in (td.epsilon_greedy, td.epsilon_greedy.py_func):
        assert fn(np.array([1.0, 3.0, 3.0]), 0.2, 0.5, 0.6) == 2


def test_nav_features_by_hand():
    f = F.features_for(Nav())
    assert f.n_features == 48 and f.n_active == 3
    s = np.array([[9, 8, 11, 15, 12, 3]])
    assert f.index(s).tolist() == [[9, 16 + 8, 32 + 11]]
    assert f.dense(s).sum() == 3 and f.dense(s)[0, [9, 24, 43]].all()


def test_feature_sizes_of_fetch_and_handover(task_sims):
    from sims import fetch, handover

    f, h = F.features_for(task_sims["fetch"]), F.features_for(task_sims["handover"])
    assert (f.n_features, f.n_active) == (58, 5)
    assert (h.n_features, h.n_active) == (173, 18)
    assert f.dims.tolist() == list(fetch.DIMS) and h.dims.tolist() == list(handover.DIMS)
    assert f.names == ("x", "y", "z", "pitch", "yaw")
    with pytest.raises(RefdopError, match="feature blocks must be non-empty"):
        F.OneHotFeatures.of([])
    with pytest.raises(RefdopError, match=r"state component 1 \(y\) must be in \[0, 12\]"):
        f.index(np.array([[0, 13, 0, 0, 0]]))


@pytest.fixture(scope="module")
def task_sims():
    import sims

    made = {task: sims.make(task) for task in ("fetch", "handover")}
    yield made
    made.clear()


@settings(max_examples=40)
@given(seed=st.integers(0, 2**32 - 1), task=st.sampled_from(["fetch", "handover"]))
def test_one_active_feature_per_block(task_sims, seed, task):
    """phi(s) of a valid state: one index inside each block, blocks in order."""
    sim = task_sims[task]
    f = F.features_for(sim)
    idx = f.index(sim.reset(np.random.default_rng(seed))[None])[0]
    assert np.all(idx >= f.offsets) and np.all(idx < f.offsets + f.dims)
    assert len(set(idx.tolist())) == f.n_active


def test_matched_budget_rule():
    c = cfg.Config()
    assert td.matched_episodes(c) == 9  # ceil(4 * (1 + 3 * 10) / (4 + 10)) = ceil(124 / 14)
    assert td.matched_episodes(cfg.Config(H=2, M=1, rollout_cap=4, descents=3)) == 5
    sim = Nav()
    keys = Keys(sim.keys, sim.keys)
    assert td.TDSearch(sim, c, td.TDParams(), make_streams(0), keys).episodes == 9
    assert td.TDSearch(sim, c, td.TDParams(td_episodes=3), make_streams(0), keys).episodes == 3


@pytest.fixture(scope="module")
def history():
    return run_algorithm(Nav(), TINY, seed=1, algo="td-search", params=TINY_PARAMS)


def _metrics(h):
    return [{k: v for k, v in r.metrics.items()} for r in h.records]


def test_runs_through_the_harness_and_counts(history):
    m = _metrics(history)
    per_iter = [r["transitions"] for r in m]
    # T real steps, td_episodes episodes each, at most H + rollout_cap transitions each
    assert all(0 < n <= 2 * 2 * 14 for n in per_iter)
    assert [r["sim_calls"] for r in m] == [r["updates"] for r in m] == list(np.cumsum(per_iter))
    assert all(r["dataset"] is None and r["lam"] is None and r["loss"] > 0 for r in m)
    assert m[1]["states_explored"] <= m[0]["states_explored"] + m[1]["states_new"]
    assert history.algorithm.w.any()  # learned, and kept across iterations
    assert history.net is None and not algorithms.get("td-search").learns


def test_deterministic_under_a_seed(history):
    again = run_algorithm(Nav(), TINY, seed=1, algo="td-search", params=TINY_PARAMS)
    assert _metrics(again) == _metrics(history)
    assert np.array_equal(again.algorithm.w, history.algorithm.w)
    other = run_algorithm(Nav(), TINY, seed=2, algo="td-search", params=TINY_PARAMS)
    assert not np.array_equal(other.algorithm.w, history.algorithm.w)


def test_weights_persist_across_iterations():
    sim = Nav()
    algo = td.TDSearch(sim, TINY, TINY_PARAMS, make_streams(0), Keys(sim.keys, sim.keys))
    algo.collect(1, lambda: None)
    after_1 = algo.w.copy()
    seen = []
    episode = algo.search.episode

    def spy(s0, rng):
        if not seen:
            seen.append(algo.search.w.copy())
        return episode(s0, rng)

    algo.search.episode = spy
    algo.collect(2, lambda: None)
    assert algo.search.w is algo.w and np.array_equal(seen[0], after_1) and after_1.any()


def test_planner_leaves_the_training_run_untouched(history):
    algo = history.algorithm
    w, pw = algo.w.copy(), algo.policy().w.copy()
    streams = {k: getattr(algo.streams, k).bit_generator.state
               for k in ("sim", "search", "net_init", "minibatch")}
    sim = Nav()
    states = np.stack([sim.reset(np.random.default_rng(k)) for k in range(3)])
    planner = algo.planner(2)
    a = planner.act(states, np.random.default_rng(0))
    assert np.array_equal(algo.w, w) and np.array_equal(algo.policy().w, pw)
    assert streams == {k: getattr(algo.streams, k).bit_generator.state for k in streams}
    assert a.dtype == np.int64 and a.shape == (3,)
    assert planner.decisions == 3 and 3 <= planner.states_explored
    assert 0 < planner.sim_calls <= 3 * TINY.eval_descents * 14
    again = algo.planner(2).act(states, np.random.default_rng(0))
    assert np.array_equal(a, again)  # the same rng, the same decisions


def test_policy_is_greedy_in_the_linear_q(history):
    algo = history.algorithm
    rng = np.random.default_rng(3)
    states = np.stack([Nav().reset(rng) for _ in range(20)])
    idx = algo.features.index(states)
    q = algo.w[:, idx].sum(-1).T  # Q(s, a) = w[a] . phi(s)
    assert np.allclose(algo.policy().q(states), q)
    assert np.array_equal(algo.policy().act(states, rng), np.argmax(algo.policy().q(states), 1))


NO_JIT_RUN = """
import json, sys
sys.path.insert(0, sys.argv[1])
import test_td_search as t
from refdop.experiment import harness
from sims.nav import Nav
harness.Run.exact = lambda self: None  # the exact solver is not TD-search's (test_exact)
print(json.dumps([r.metrics for r in harness.run_algorithm(Nav(), t.TINY, 1, "td-search",
                                                    params=t.TINY_PARAMS).records]))
"""
#: the metrics of the exact ground truth, which the run above leaves out
EXACT = ("optimal_reward", "gap_closed")


def test_the_run_without_jit_gives_the_same_metrics(history):
    """TD-search's kernels as plain Python: the same run, metric for metric (the exact
    solver's ground truth aside: value iteration in plain Python would take minutes)."""
    env = {**os.environ, "NUMBA_DISABLE_JIT": "1"}
    out = subprocess.run([sys.executable, "-c", NO_JIT_RUN, HERE], env=env, capture_output=True,
                         text=True, check=True, cwd=os.path.dirname(HERE))
    plain = json.loads(out.stdout.strip().splitlines()[-1])
    jitted = json.loads(json.dumps(_metrics(history)))
    assert len(plain) == len(jitted) == TINY.iterations
    for p, j in zip(plain, jitted, strict=True):
        assert p.keys() == j.keys()
        skipped = [k for k in p if k in EXACT or k.startswith("exact_")]
        assert all(p[k] is None for k in skipped) and j["optimal_reward"] is not None
        assert {k: v for k, v in p.items() if k not in skipped} == \
            {k: v for k, v in j.items() if k not in skipped}
