"""The one search (refdop.search.kernel, Sec. 3.2) through its drivers: what a call
computes (candidates, Eq. 3, transitions, returns, backup), the design's claims
(resuming a stopped search, growing a full tree, rows filled on demand), determinism
and JIT parity on every task."""

import os
import subprocess
import sys
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from searchcase import (
    CASES,
    PLANS,
    Q_KINDS,
    Case,
    Recorded,
    case_arrays,
    dump,
    make_sim,
    params_of,
    rule_of,
    run_case,
    run_plan,
)

import sims
from refdop.errors import RefdopError
from refdop.search import QRows, Search, admissible_mask
from refdop.search import tree as T
from sims.nav import Nav

HERE = os.path.dirname(__file__)
ROOT = os.path.dirname(HERE)
NAMES = [c.name for c in CASES]


@pytest.fixture(scope="module")
def searches():
    """Every parity case, run once here (jitted): name -> (case, sim, search, results)."""
    return {c.name: (c, *run_case(c)) for c in CASES}


def committed(result):
    """The (descent, depth) of every committed step of one call, in commit order."""
    return [tuple(x) for x in np.argwhere(result.trace.node >= 0)]


@pytest.mark.parametrize("name", NAMES)
def test_visit_counts_add_up(name, searches):
    case, _, search, results = searches[name]
    tr, n, M = search.tree, search.tree.n_nodes, case.M
    assert np.array_equal(tr.node_visits[:n], tr.eta[:n].sum(1) + tr.node_terminations[:n])
    # each executed step backs up M returns, starting at the node it reached
    assert tr.node_terminations[:n].sum() == M * sum(len(r.executed) for r in results)
    assert np.all(tr.eta[:n] % M == 0)
    assert np.all((tr.eta[:n] > 0) <= (tr.child[:n] != T.UNEXPANDED))
    searched = tr.candidate[:n].any(1)  # expanded edges belong to searched nodes
    assert np.all((tr.child[:n] != T.UNEXPANDED).any(1) <= searched)
    for k in range(n):  # the key is the state's
        assert tr.node_key[k] == search.sim.key(tr.node_state[k])


@pytest.mark.parametrize("name", NAMES)
def test_every_step_is_eq2_then_eq3(name, searches):
    """Each committed step's candidate set is Eq. 2 on Q(s) with the row's uniforms (or
    every action, or the one drawn action), never empty, with the argmax of Q; its
    scores are Eq. 3 on the statistics before the step, and a* their tie-broken argmax."""
    case, sim, search, results = searches[name]
    p = case.params()
    for r in results:
        tr, U = r.trace, r.uniforms
        for d, h in committed(r):
            value, eta, mask, u = tr.value[d, h], tr.eta[d, h], tr.mask[d, h], U[d, h]
            A = sim.n_actions
            if case.rule == "admissible":
                assert np.array_equal(mask, admissible_mask(value, case.lam, p.eps_A,
                                                            case.eps_mode, u[0], u[1]))
                assert mask[np.argmax(value)] and np.all(mask[value == value.max()])
                assert np.array_equal(tr.scores[d, h], T.ucb_scores(value, eta, mask, p.C))
                assert tr.action[d, h] == T.select_action(value, eta, mask, p.C, u[2])
            elif case.rule == "all":
                assert mask.all()
            else:
                assert np.flatnonzero(mask).tolist() == [min(int(u[0] * A), A - 1)]
            assert mask[tr.action[d, h]]


@pytest.mark.parametrize("name", [n for n in NAMES if ".admissible." in n])
def test_tree_q_and_candidates_are_the_nodes_last_search(name, searches):
    case, sim, search, _ = searches[name]
    tr = search.tree
    searched = np.flatnonzero(tr.candidate[: tr.n_nodes].any(1))
    assert searched.size > 0
    q = Q_KINDS[case.q](sim)(tr.node_state[searched])
    assert np.array_equal(tr.q[searched], q)
    if case.eps_mode == "offset":
        for n, row in zip(searched, q, strict=True):
            assert np.array_equal(tr.candidate[n], admissible_mask(row, case.lam,
                                                                   case.params().eps_A,
                                                                   "offset"))


def test_random_uct_has_one_candidate_per_node_and_vanilla_all(searches):
    for name, (case, sim, search, _) in searches.items():
        tr = search.tree
        searched = tr.candidate[: tr.n_nodes].any(1)
        if case.rule == "one-random":
            assert search.candidates_mean() == 1.0
            assert np.all(tr.candidate[: tr.n_nodes].sum(1) <= 1), name
            assert search.nodes_expanded <= sim.n_actions * searched.sum()
        elif case.rule == "all":
            assert search.candidates_mean() == sim.n_actions
            # a node expands every action the first time it is searched, never again
            assert search.nodes_expanded == sim.n_actions * searched.sum(), name


@pytest.mark.parametrize("name", NAMES)
def test_executed_and_rollout_transitions_follow_the_simulator(name, searches):
    """The executed step of (descent d, depth h) is the simulator's step with the row's
    noise pair U[d, h, 3:5]; a descent is one path from the root, cut at a terminal
    state. After a non-terminal executed step come its M roll-outs, each a chain of
    simulator steps from the step's next state with its own uniforms (kernel
    docstring), epsilon-greedy: floor(u1 A) with probability rollout_eps, else the
    argmax of Q ('q') or a uniform action ('random')."""
    case, sim, _, results = searches[name]
    p, A = case.params(), sim.n_actions
    off = 5 + 2 * A
    q_fn = Q_KINDS[case.q](sim)
    for r in results:
        ex, ro, steps, U = r.executed, r.rollouts, committed(r), r.uniforms
        assert len(ex) == len(steps) >= 1
        u = np.stack([U[d, h, 3:5] for d, h in steps])
        nxt, rew, term = sim.step_batch_uniforms(ex.states, ex.actions, u)
        np.testing.assert_array_equal(nxt, ex.next_states)
        np.testing.assert_array_equal(rew, ex.rewards)
        np.testing.assert_array_equal(term, ex.terminals)
        i = 0  # the next roll-out transition
        for k, (d, h) in enumerate(steps):
            if h > 0:
                assert steps[k - 1] == (d, h - 1)
                np.testing.assert_array_equal(ex.states[k], ex.next_states[k - 1])
            assert not ex.terminals[k] or k + 1 == len(steps) or steps[k + 1][1] == 0
            if ex.terminals[k]:
                continue
            for m in range(p.M):
                s = ex.next_states[k]
                for j in range(p.rollout_cap):
                    b = off + 5 * (m * p.rollout_cap + j)
                    np.testing.assert_array_equal(ro.states[i], s)
                    a = int(ro.actions[i])
                    if U[d, h, b] < p.rollout_eps:
                        assert a == min(int(U[d, h, b + 1] * A), A - 1)
                    elif case.rollout == "q":
                        assert a == int(np.argmax(q_fn(s[None])[0]))
                    elif case.rollout == "random":
                        assert a == min(int(U[d, h, b + 2] * A), A - 1)
                    s2, r2, t2 = sim.step_batch_uniforms(s[None], np.array([a]),
                                                         U[d, h, b + 3:b + 5][None])
                    np.testing.assert_array_equal(ro.next_states[i], s2[0])
                    assert (ro.rewards[i], ro.terminals[i]) == (r2[0], t2[0])
                    i += 1
                    s = s2[0]
                    if t2[0]:
                        break
        assert i == len(ro) >= 1


def test_returns_are_consistent_with_gamma():
    """H = 1, M = 1, one-step roll-outs, no noise: the edge value is r1 + gamma * r2, r2
    the roll-out step's reward; the trace's G and backed replay the same arithmetic."""
    sim = Nav(noise=0.0)
    params = params_of(H=1, M=1, rollout_cap=1, gamma=0.8, descents=1, dataset_rollouts=True)
    search = Search(sim, rule_of("vanilla-uct"), params)
    s = np.array([0, 5, 10, 15, 12, 3])
    res = search.run(s, 0.5, np.random.default_rng(0), rollout="random", trace=True)
    a, r1 = int(res.executed.actions[0]), res.executed.rewards[0]
    assert len(res.rollouts) == 1
    np.testing.assert_array_equal(res.rollouts.states[0], res.executed.next_states[0])
    r2 = res.rollouts.rewards[0]
    assert r2 == sim.reward(res.rollouts.next_states[0])
    root = search.tree.find(sim.key(s))
    assert search.tree.eta[root, a] == 1
    assert search.tree.edge_value_sum[root, a] == r1 + 0.8 * r2
    assert res.trace.G[0, 0, 0] == r2 and res.trace.backed[0, 0, 0, 0] == r1 + 0.8 * r2


def test_no_rollouts_leave_a_leaf_worth_zero():
    """rollout_cap = 0: the M returns of a leaf are 0, so an edge's value is the executed
    path's discounted rewards alone, and no roll-out step is taken."""
    sim = Nav(noise=0.0)
    params = params_of(H=2, M=3, rollout_cap=0, gamma=0.8, descents=1, dataset_rollouts=True)
    search = Search(sim, "all", params)
    s = np.array([0, 5, 10, 15, 12, 3])
    res = search.run(s, 0.5, np.random.default_rng(0), rollout="random", trace=True)
    ex = res.executed
    assert len(ex) == 2 and len(res.rollouts) == 0
    assert search.sim_calls == 2 + search.nodes_expanded  # executed steps and expansions
    root, a = search.tree.find(sim.key(s)), int(ex.actions[0])
    assert not res.trace.G.any()
    assert search.tree.edge_value_sum[root, a] == 3 * ex.rewards[0] + 3 * (
        ex.rewards[0] + 0.8 * ex.rewards[1])


def test_returns_of_a_two_step_path_by_hand():
    """H = 2, M = 2, cap 2: G_m = r_a + gamma r_b from each roll-out; the root edge gets
    r1 + gamma (r2 + gamma G_m) for the second step's returns and r1 + gamma G'_m for
    the first's (trace.backed), and the sums are the backup's."""
    sim = Nav(noise=0.0)
    g = 0.8
    params = params_of(H=2, M=2, rollout_cap=2, gamma=g, descents=1, dataset_rollouts=True)
    search = Search(sim, "all", params)
    s = np.array([0, 5, 10, 15, 12, 3])
    res = search.run(s, 0.5, np.random.default_rng(3), rollout="random", trace=True)
    ex, ro, tr = res.executed, res.rollouts, res.trace
    assert len(ex) == 2 and len(ro) == 8  # 2 steps x 2 roll-outs x 2 steps, no goal
    G = ro.rewards.reshape(2, 2, 2) @ np.array([1.0, g])  # [step, m]
    np.testing.assert_array_equal(tr.G[0], G)
    first = ex.rewards[0] + g * G[0]
    second = ex.rewards[0] + g * (ex.rewards[1] + g * G[1])
    np.testing.assert_array_equal(tr.backed[0, 0, 0], first)
    np.testing.assert_array_equal(tr.backed[0, 1, 0], second)
    root, a = search.tree.find(sim.key(s)), int(ex.actions[0])
    assert search.tree.edge_value_sum[root, a] == pytest.approx(first.sum() + second.sum(),
                                                                abs=1e-15)
    assert search.tree.eta[root, a] == 4


def test_terminal_leaf_uses_the_terminal_value():
    """One step from the goal: the executed step reaches it, V = r / (1 - gamma) when
    absorbing, 0 when masked; the descent stops there."""
    sim = Nav(noise=0.0)
    s = np.array([14, 12, 3, 15, 12, 3])  # robot 0 one square left of its target

    def q(states):
        out = np.zeros((len(states), 125))
        out[:, 3] = 1.0  # robot 0 right, the others stay
        return out

    for mode, expect in (("absorbing", 1.0 + 0.8 * 1.0 / 0.2), ("mask", 1.0)):
        search = Search(sim, rule_of("dop"), params_of(H=2, M=2, terminal=mode))
        res = search.run(s, 0.5, np.random.default_rng(0), q=QRows(q, 125, sim), rollout="q")
        assert len(res.executed) == search.params.descents  # one step per descent
        assert res.executed.terminals.all()
        root = search.tree.find(sim.key(s))
        assert search.tree.edge_value_sum[root, 3] / search.tree.eta[root, 3] == \
            pytest.approx(expect)
        goal = search.tree.find(sim.key(res.executed.next_states[0]))
        assert search.tree.node_terminal[goal] and search.tree.eta[goal].sum() == 0


def test_a_terminal_root_searches_nothing():
    sim = Nav(noise=0.0)
    goal = np.array([15, 12, 3, 15, 12, 3])
    search = Search(sim, "all", params_of())
    res = search.run(goal, 0.5, np.random.default_rng(0), rollout="tree")
    assert len(res.executed) == 0 and search.sim_calls == 0 and search.tree.n_nodes == 1


def test_bad_calls_are_one_error_line():
    sim = Nav()
    with pytest.raises(RefdopError, match="candidate rule must be one of admissible"):
        Search(sim, "greedy", params_of())
    with pytest.raises(RefdopError, match="admissible candidate rule needs q"):
        Search(sim, "admissible", params_of()).run(sim.reset(np.random.default_rng(0)), 0.5,
                                                   np.random.default_rng(0))
    with pytest.raises(RefdopError, match="needs Q rows, but no q_fn"):
        Search(sim, "all", params_of()).run(sim.reset(np.random.default_rng(0)), 0.5,
                                            np.random.default_rng(0), rollout="q")


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), task=st.sampled_from(sorted(sims.TASKS)),
       rule=st.sampled_from(["admissible", "all", "one-random"]),
       eps_mode=st.sampled_from(["offset", "probability"]), q=st.sampled_from(["distinct",
                                                                              "ties"]))
def test_search_invariants_hold_on_random_workloads(seed, task, rule, eps_mode, q):
    """Admissible sets are never empty and hold the argmax; visits = sum eta +
    terminations; a* is a candidate; executed steps chain from the root."""
    rollout = {"admissible": "q", "all": "tree", "one-random": "random"}[rule]
    case = Case(task, rule, rollout, eps_mode, 0.1, q, calls=2, seed=seed)
    _, search, results = run_case(case)
    tr, n = search.tree, search.tree.n_nodes
    assert np.array_equal(tr.node_visits[:n], tr.eta[:n].sum(1) + tr.node_terminations[:n])
    for r in results:
        steps = committed(r)
        assert len(steps) == len(r.executed) >= 1
        for d, h in steps:
            mask, value = r.trace.mask[d, h], r.trace.value[d, h]
            assert mask.any() and mask[r.trace.action[d, h]]
            if rule == "admissible":
                assert mask[np.argmax(value)]
        root = r.executed.states[0]
        assert all(np.array_equal(r.executed.states[k], root)
                   for k, (_, h) in enumerate(steps) if h == 0)


# --- the design's claims ---------------------------------------------------------------------
def _rows_from_the_start(case: Case, states: np.ndarray) -> tuple[QRows, Recorded]:
    sim = make_sim(case.task, case.noise)
    q_fn = Recorded(Q_KINDS[case.q](sim))
    rows = QRows(q_fn, sim.n_actions, sim)
    rows.fill(states)
    q_fn.calls = 0
    return rows, q_fn


@pytest.mark.parametrize("name", [n for n in NAMES if ".q." in n or ".admissible." in n])
def test_a_stopped_search_resumes_as_if_every_row_was_there(name):
    """Q rows filled when the kernel stops for them (STOPPED, then resumed at its cursor)
    give the same trees, transitions and traces as rows that were all present from the
    start (every state of the task, where it is enumerable; else every row the first
    run asked for), which never stop."""
    case = next(c for c in CASES if c.name == name)
    sim = make_sim(case.task, case.noise)
    q_fn = Recorded(Q_KINDS[case.q](sim))
    on_demand = case_arrays_with(case, QRows(q_fn, sim.n_actions, sim))
    assert q_fn.calls >= 2  # it stopped (at least at the first step of each call)
    every = sim.all_states()
    rows, counted = _rows_from_the_start(case, q_fn.states if every is None else every)
    present = case_arrays_with(case, rows)
    assert counted.calls == 0  # never stopped
    assert on_demand.keys() == present.keys()
    for k in on_demand:
        assert np.array_equal(on_demand[k], present[k], equal_nan=True), k


def case_arrays_with(case: Case, rows: QRows) -> dict:
    _, search, results = run_case(case, q_rows=rows)
    out = {f"tree/{k}": v for k, v in search.tree.arrays().items()}
    out["counts"] = np.array([search.explored.total, search.nodes_expanded, search.sim_calls])
    for j, r in enumerate(results):
        for f in ("states", "actions", "rewards", "next_states", "terminals"):
            out[f"{j}/{f}"] = getattr(r.executed, f)
            out[f"{j}/ro/{f}"] = getattr(r.rollouts, f)
        for f in ("node", "value", "mask", "scores", "action", "G"):
            out[f"{j}/trace/{f}"] = getattr(r.trace, f)
    return out


@pytest.mark.parametrize("name", NAMES)
def test_a_full_tree_grows_into_the_big_trees_search(name):
    """A tree of 8 nodes fills at once (FULL), grows and resumes: the same result as a
    tree big enough from the start."""
    case = next(c for c in CASES if c.name == name)
    small = case_arrays(case)
    big = case_arrays(replace(case, capacity=4096))
    assert small["counts"][-1] > 8  # it did fill and grow
    assert small.keys() == big.keys()
    for k in small:
        assert np.array_equal(small[k], big[k], equal_nan=True), k


@pytest.mark.parametrize("plan", [p for p in PLANS if p.rule == "admissible"],
                         ids=lambda p: p.name)
def test_the_planner_acts_the_same_with_rows_present_or_filled_on_demand(plan):
    on_demand, q_fn = run_plan(plan)
    assert q_fn.calls >= 1
    every = make_sim(plan.task, plan.noise).all_states()
    present, counted = run_plan(plan, prefill=q_fn.states if every is None else every)
    assert counted.calls == 0
    for k in on_demand:
        assert np.array_equal(on_demand[k], present[k]), k


def test_the_planner_grows_its_scratch_tree():
    """A planner whose scratch tree is too small (FULL) grows it and decides as one with a
    big tree."""
    from searchcase import planner_of

    plan = PLANS[0]
    out = []
    for cap in (2, 4096):
        planner, _, states = planner_of(plan)
        planner.tree = T.Tree(planner.sim.n_actions, planner.sim.state_shape[0], cap)
        out.append((planner.act(states, np.random.default_rng(9)).tolist(),
                    planner.states_explored, planner.sim_calls, planner.tree.capacity))
    assert out[0][:3] == out[1][:3] and out[0][3] > 2


# --- determinism and JIT parity ----------------------------------------------------------------
def test_same_seed_same_trees_transitions_and_decisions(tmp_path):
    cases, plans = CASES[::4], PLANS[::3]
    dump(tmp_path / "a.npz", cases, plans)
    dump(tmp_path / "b.npz", cases, plans)
    za, zb = np.load(tmp_path / "a.npz"), np.load(tmp_path / "b.npz")
    assert sorted(za.files) == sorted(zb.files)
    for k in za.files:
        assert np.array_equal(za[k], zb[k], equal_nan=True), k
    other = case_arrays(replace(CASES[0], seed=1))
    assert not np.array_equal(other["0/executed/states"], za[f"{CASES[0].name}/0/executed/states"])


def test_jit_and_plain_python_give_identical_searches(tmp_path):
    """Every case of tests/searchcase.py, jitted and under NUMBA_DISABLE_JIT=1: every tree
    array, counter, transition and trace equal (the planner's decisions: test_planner)."""
    jit, py = tmp_path / "jit.npz", tmp_path / "py.npz"
    dump(jit, plans=[])
    env = {**os.environ, "NUMBA_DISABLE_JIT": "1", "PYTHONPATH": os.pathsep.join([HERE, ROOT])}
    subprocess.run([sys.executable, os.path.join(HERE, "searchcase.py"), str(py), "cases"],
                   env=env, check=True, timeout=600, cwd=ROOT)
    za, zb = np.load(jit), np.load(py)
    assert sorted(za.files) == sorted(zb.files)
    for k in za.files:
        assert za[k].dtype == zb[k].dtype, k
        assert np.array_equal(za[k], zb[k], equal_nan=True), k
    assert all(f"{c.name}/tree/node_key" in za.files for c in CASES)
