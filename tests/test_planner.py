"""Planner evaluation (Sec. 4.1, 'the cumulative reward obtained during executions'):
the jitted planner equals the Python search, JIT parity, determinism, and the
training run is untouched by it."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest
from searchcase import params_of

import sims
from refdop import config as cfg
from refdop.agent.planner import FastSearchPlanner, SearchPlanner, root_action
from refdop.agent.policy import EpsilonGreedy
from refdop.experiment.harness import run_algorithm
from refdop.search import tree as T
from refdop.search.sim_kernels import planning_kernels
from refdop.search.uct import Search
from sims.nav import Nav

HERE = os.path.dirname(__file__)
TINY = cfg.with_overrides(cfg.preset("nav"), ["iterations=2", "T=3", "eval_episodes=4",
                                              "eval_horizon=5", "eval_descents=3"])


def distinct_q(sim):
    """A stand-in Q with no ties within a row, so that no search depends on a tie-break."""
    def q(states):
        keys = sim.keys(states).astype(np.float64)
        return np.sin(keys[:, None] * 0.0137 + np.arange(sim.n_actions)[None, :] * 1.3)
    return q


class Greedy:
    """pi(s) = argmax_a q(s, a), as QPolicy on a stand-in q."""

    def __init__(self, q):
        self.q = q

    def act(self, states, rng):
        return np.argmax(self.q(states), axis=1).astype(np.int64)


@pytest.mark.parametrize("task", ["nav", "fetch", "handover"])
def test_jitted_planner_builds_the_python_search_tree(task):
    """No noise, offset Eq. 2, distinct Q, greedy roll-outs: nothing depends on a random
    draw, so both planners must take the same actions with the same tree statistics."""
    sim = sims.make(task, noise=0.0)
    q = distinct_q(sim)
    params = params_of(H=3, M=2, rollout_cap=4, descents=6, eps_mode="offset", eps_A=0.1,
                       noise=0.0)
    rng = np.random.default_rng(0)
    states = np.stack([sim.reset(rng) for _ in range(6)])
    fast = FastSearchPlanner(sim, planning_kernels(sim), "admissible", params, q, 0.5, 0.0)
    fast_actions = fast.act(states, np.random.default_rng(1))
    slow_actions, explored, calls = [], 0, 0
    for s in states:
        search = Search(sim, "admissible", params)
        search.run(s, 0.5, np.random.default_rng(2), q_fn=q,
                   rollout_policy=EpsilonGreedy(Greedy(q), 0.0, sim.n_actions).act)
        slow_actions.append(root_action(search.tree, search.tree.find(sim.key(s)), "mean"))
        explored += search.explored.total
        calls += search.sim_calls
    assert fast_actions.tolist() == slow_actions
    assert (fast.states_explored, fast.sim_calls) == (explored, calls)


def test_jitted_planner_visit_counts_add_up():
    sim = Nav()
    fast = FastSearchPlanner(sim, planning_kernels(sim), "all", params_of(descents=5), None,
                             0.5, 0.1)
    rng = np.random.default_rng(0)
    fast.act(np.stack([sim.reset(rng) for _ in range(3)]), rng)
    node_key, _, visits, _, terms, child, eta = fast.tree[:7]
    n = int((node_key >= 0).sum())  # the last decision's nodes
    assert np.array_equal(visits[:n], eta[:n].sum(1) + terms[:n])
    assert np.all((eta[:n] > 0) <= (child[:n] != T.UNEXPANDED))


def test_root_action_rules():
    tree = T.Tree(4, 2)
    tree.nodes_for(np.array([7]), 0, np.array([False]))
    tree.eta[0] = [0, 3, 5, 5]
    tree.edge_value_sum[0] = [9.0, 6.0, 5.0, 7.5]  # means: -, 2.0, 1.0, 1.5
    assert root_action(tree, 0, "mean") == 1
    assert root_action(tree, 0, "visits") == 3  # most visited, tie broken by the mean
    tree.eta[0] = 0
    assert root_action(tree, 0, "mean") == -1


@pytest.mark.parametrize("algo", ["dop", "vanilla-uct", "random-uct"])
def test_planner_leaves_training_unchanged_and_is_deterministic(algo):
    on = run_algorithm(Nav(), TINY, 1, algo)
    again = run_algorithm(Nav(), TINY, 1, algo)
    off = run_algorithm(Nav(), cfg.with_overrides(TINY, ["eval_planner=false"]), 1, algo)
    heads = ("reward", "reward_std", "success", "episode_rewards")
    for a, b, c in zip(on.records, again.records, off.records, strict=True):
        assert json.dumps(a.metrics, sort_keys=True) == json.dumps(b.metrics, sort_keys=True)
        for k, v in c.metrics.items():
            if not k.startswith("planner") and k not in heads:
                assert a.metrics[k] == v, k
        assert c.metrics["planner_reward"] is None
        assert c.metrics["reward"] == c.metrics["policy_reward"]
        assert a.metrics["reward"] == a.metrics["planner_reward"]
        assert a.metrics["planner_states"] >= 1 and a.metrics["planner_sim_calls"] >= 1


def test_python_planner_serves_simulators_without_kernels():
    """The image key (no jitted identity) takes the Python search planner."""
    from refdop.experiment.harness import Run

    c = cfg.with_overrides(TINY, ["key=image"])
    run = Run(Nav(), c, 0, "dop")
    recs = list(run.iterations())
    assert isinstance(run.algorithm.planner(2), SearchPlanner)
    assert recs[-1].metrics["planner_reward"] is not None


CASE = """
import numpy as np, sys
sys.path.insert(0, {here!r})
from searchcase import params_of
from refdop.agent.planner import FastSearchPlanner
from refdop.search.sim_kernels import planning_kernels
from sims.nav import Nav
sim = Nav()
out = []
for rule in ("admissible", "all", "one-random"):
    q = (lambda s: np.cos(sim.keys(s)[:, None] * 0.01 + np.arange(125)[None, :])) \\
        if rule == "admissible" else None
    p = FastSearchPlanner(sim, planning_kernels(sim), rule, params_of(H=2, M=1, rollout_cap=3,
                          descents=2), q, 0.5, 0.2)
    rng = np.random.default_rng(4)
    a = p.act(np.stack([sim.reset(rng) for _ in range(3)]), rng)
    out += a.tolist() + [p.states_explored, p.sim_calls]
print(out)
"""


def test_jitted_planner_equals_pure_python():
    code = CASE.format(here=HERE)
    env = {**os.environ, "NUMBA_DISABLE_JIT": "1"}
    jit = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, timeout=240)
    py = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                        check=True, timeout=240, env=env)
    assert jit.stdout == py.stdout and jit.stdout.strip()
