"""Planner evaluation (Sec. 4.1, 'the cumulative reward obtained during executions'):
a planner decision is the training search on a fresh tree, its statistics add up, it
never touches the training run, and it is deterministic and the same without JIT."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest
from searchcase import PLANS, Q_KINDS, dump, params_of

import sims
from refdop import config as cfg
from refdop.agent.planner import GreedyPlanner, SearchPlanner
from refdop.experiment.harness import Run, run_algorithm
from refdop.search import QRows, Search
from refdop.search import tree as T
from refdop.search.search import ROOT_MODES
from sims.nav import Nav

HERE = os.path.dirname(__file__)
ROOT = os.path.dirname(HERE)
TINY = cfg.with_overrides(cfg.preset("nav"), ["iterations=2", "T=3", "eval_episodes=4",
                                              "eval_horizon=5", "eval_descents=3"])


class GivenUniforms:
    """Stands in for Search.run's rng: hands out the planner's block of uniforms."""

    def __init__(self, U):
        self.U = U

    def random(self, shape):
        assert tuple(shape) == self.U.shape
        return self.U


@pytest.mark.parametrize("task", sorted(sims.TASKS))
@pytest.mark.parametrize("rule, rollout, q, root", [
    ("admissible", "q", "ties", "mean"), ("admissible", "random", "distinct", "visits"),
    ("all", "random", None, "reward"), ("one-random", "random", None, "visits")])
def test_a_decision_is_the_training_search_on_a_fresh_tree(task, rule, rollout, q, root):
    """The planner speculates on missing Q rows and reruns (kernel docstring); the
    training search stops and resumes. With the same uniforms both build the same tree:
    the same root action, explored states and simulator calls."""
    sim = sims.make(task, noise=0.1)
    params = params_of(H=3, M=2, rollout_cap=3, descents=4, eps_mode="probability")
    q_fn = Q_KINDS[q](sim) if q else None
    planner = SearchPlanner(sim, rule, params, q_fn, 0.6, rollout, root=root)
    rng = np.random.default_rng(0)
    states = np.stack([sim.reset(rng) for _ in range(3)])
    actions = planner.act(states, np.random.default_rng(1))
    U = np.random.default_rng(1).random((len(states), *planner.shape))
    explored = calls = 0
    for k, s in enumerate(states):
        search = Search(sim, rule, params)
        rows = QRows(q_fn, sim.n_actions, sim) if q_fn else None
        search.run(s, 0.6, GivenUniforms(U[k:k + 1]), q=rows, rollout=rollout)
        n = search.tree.find(sim.key(s))
        tr = search.tree
        a = T.root_action(tr.eta[n], tr.edge_value_sum[n], tr.child[n], tr.edge_reward[n],
                          ROOT_MODES[root])
        assert a >= 0 and actions[k] == a
        explored += search.tree.n_nodes
        calls += search.sim_calls
    assert (planner.decisions, planner.states_explored, planner.sim_calls) == (3, explored,
                                                                                calls)


def test_visit_counts_add_up_and_a_terminal_root_falls_back():
    sim = Nav()
    planner = SearchPlanner(sim, "all", params_of(descents=5), None, 0.5, "random")
    rng = np.random.default_rng(0)
    planner.act(np.stack([sim.reset(rng) for _ in range(3)]), rng)
    tr, n = planner.tree, planner.tree.n_nodes  # the last decision's tree
    assert n > 1
    assert np.array_equal(tr.node_visits[:n], tr.eta[:n].sum(1) + tr.node_terminations[:n])
    assert np.all((tr.eta[:n] > 0) <= (tr.child[:n] != T.UNEXPANDED))
    goal = np.array([[15, 12, 3, 15, 12, 3]])
    calls = planner.sim_calls
    a = planner.act(goal, np.random.default_rng(5))
    fallback = np.random.default_rng(5)
    fallback.random((1, *planner.shape))
    assert a.tolist() == fallback.integers(0, sim.n_actions, 1).tolist()  # nothing to search
    assert planner.sim_calls == calls


def test_the_planner_reads_the_training_tree_and_leaves_it_alone():
    """vanilla-UCT's planner rolls out greedily in the training tree ('tree'), read only."""
    run = Run(Nav(), TINY, 0, "vanilla-uct")
    next(run.iterations())
    algo = run.algorithm
    before = algo.search.tree.arrays()
    planner = algo.planner(1)
    assert isinstance(planner, SearchPlanner) and planner.policy_tree is algo.search.tree
    rng = np.random.default_rng(0)
    planner.act(np.stack([Nav().reset(rng) for _ in range(3)]), rng)
    after = algo.search.tree.arrays()
    for k in before:
        assert np.array_equal(before[k], after[k], equal_nan=True), k


@pytest.mark.parametrize("algo", ["dop", "vanilla-uct", "random-uct"])
def test_planner_leaves_training_unchanged_and_is_deterministic(algo):
    on = run_algorithm(Nav(), TINY, 1, algo)
    again = run_algorithm(Nav(), TINY, 1, algo)
    off = run_algorithm(Nav(), cfg.with_overrides(TINY, ["eval_planner=false"]), 1, algo)
    # the headline evaluation is the planner's when it runs, and Q* is compared on the
    # states its episodes visited: all else is training's and must not move
    heads = ("reward", "reward_std", "success", "episode_rewards", "gap_closed")
    for a, b, c in zip(on.records, again.records, off.records, strict=True):
        assert json.dumps(a.metrics, sort_keys=True) == json.dumps(b.metrics, sort_keys=True)
        for k, v in c.metrics.items():
            evaluated = k.startswith("planner") or k in heads or (
                k.startswith("exact_") and k.endswith("_eval"))
            if not evaluated:
                assert a.metrics[k] == v, k
        assert c.metrics["planner_reward"] is None
        assert c.metrics["reward"] == c.metrics["policy_reward"]
        assert a.metrics["reward"] == a.metrics["planner_reward"]
        assert a.metrics["planner_states"] >= 1 and a.metrics["planner_sim_calls"] >= 1


@pytest.mark.parametrize("algo", ["dop", "vanilla-uct"])
def test_the_image_key_only_changes_how_states_are_counted(algo):
    """config.key = 'image' counts explored states by Sec. 3.2's image comparison; the
    tree, and so every decision, stays keyed by the exact state: every other metric of
    the run is the same."""
    exact = Run(Nav(), TINY, 0, algo)
    image = Run(Nav(), cfg.with_overrides(TINY, ["key=image"]), 0, algo)
    for a, b in zip(exact.iterations(), image.iterations(), strict=True):
        assert a.metrics["planner_reward"] is not None
        for k, v in a.metrics.items():
            if not k.startswith("states_"):
                assert b.metrics[k] == v, k
    assert isinstance(image.algorithm.planner(2), SearchPlanner)


def test_dqn_plans_with_its_greedy_policy():
    run = Run(Nav(), cfg.with_overrides(TINY, ["iterations=1"]), 0, "dqn")
    rec = next(run.iterations())
    assert isinstance(run.algorithm.planner(1), GreedyPlanner)
    assert rec.metrics["planner_reward"] == rec.metrics["policy_reward"]


def test_jit_and_plain_python_plan_identically(tmp_path):
    """Every planner workload of tests/searchcase.py (every task, every rule, Q rows
    filled on demand and kept across two act calls), jitted and under
    NUMBA_DISABLE_JIT=1: the same actions, explored states and simulator calls."""
    jit, py = tmp_path / "jit.npz", tmp_path / "py.npz"
    dump(jit, cases=[])
    env = {**os.environ, "NUMBA_DISABLE_JIT": "1", "PYTHONPATH": os.pathsep.join([HERE, ROOT])}
    subprocess.run([sys.executable, os.path.join(HERE, "searchcase.py"), str(py), "plans"],
                   env=env, check=True, timeout=600, cwd=ROOT)
    za, zb = np.load(jit), np.load(py)
    assert sorted(za.files) == sorted(zb.files) == sorted(
        f"{p.name}/{k}" for p in PLANS for k in ("actions", "counts"))
    for k in za.files:
        assert za[k].dtype == zb[k].dtype and np.array_equal(za[k], zb[k]), k
    assert len({za[f"{p.name}/actions"].tobytes() for p in PLANS}) > len(PLANS) // 2
