"""The oracle's search cases (docs/spec/search.md): each exercises what it names, refdop
solves them from their inputs alone, and neither the missing-row protocols, nor the
tree's capacity, nor libm's last bit can change what they record."""

from __future__ import annotations

import json
import pathlib

import numpy as np
import pytest

import sims
from refdop.oracle import cases_search as S
from refdop.oracle import cases_search_build as B
from refdop.oracle import suite
from refdop.oracle.suite import OracleError
from refdop.search import admissible_mask
from refdop.search import kernel as K

VECTORS = pathlib.Path(__file__).resolve().parent / "oracle"
A, OFF = 125, 5 + 2 * 125
NAV = sims.make("nav")


@pytest.fixture(scope="module")
def cases() -> dict:
    m = json.loads((VECTORS / suite.MANIFEST).read_text())
    return {e["name"][7:]: suite.load_case(VECTORS, e) for e in m["cases"]
            if e["stage"] == "search"}


@pytest.fixture(scope="module")
def solved(cases) -> dict:
    """name -> (outputs, the Search.run results with their full traces)."""
    return {n: S.solve(c.inputs, c.params) for n, c in cases.items()}


def _out(solved, name):
    return solved[name][0]


def _steps(solved, name):
    """(k, d, h, trace row) of every committed step of a 'calls' case."""
    for k, r in enumerate(solved[name][1]["results"]):
        tr = r.trace
        for d, h in zip(*np.nonzero(tr.node >= 0), strict=True):
            yield k, d, h + 1, {f: getattr(tr, f)[d, h] for f in tr._fields}


def _preloaded(c) -> dict:
    return {**c.inputs, **{f"{t}.preloaded": np.ones_like(c.inputs[f"{t}.preloaded"])
                           for t in ("q", "qr") if f"{t}.keys" in c.inputs}}


def _same(a: dict, b: dict, skip=("fills.",)) -> None:
    for f in a:
        if not f.startswith(skip):
            assert np.array_equal(a[f], b[f], equal_nan=a[f].dtype.kind == "f"), f


def test_every_search_case_is_in_the_suite_and_the_spec(cases):
    spec = (pathlib.Path(__file__).resolve().parents[1] / "docs/spec/search.md").read_text()
    assert len(cases) >= 25
    for name in cases:
        assert f"`{name}`" in spec[spec.index("## Cases"):], name


def test_missing_rows_change_no_result(cases, solved):
    """Stop and resume (training) and speculation (planner) give the outputs of a table
    that holds every row from the start: the kernel never commits a made-up row."""
    for name in ("fill_rows", "planner.dop"):
        c = cases[name]
        assert not c.inputs["q.preloaded"].any()
        _same(_out(solved, name), S.solve(_preloaded(c), c.params)[0])
    fills = _out(solved, "fill_rows")
    assert set(fills["fills.table"].tolist()) == {0, 1} and fills["fills.batch"].max() >= 3


def test_capacity_changes_no_result(cases, solved):
    for name in ("persistent", "vanilla_uct", "planner.dop"):
        _same(_out(solved, name), S.solve(cases[name].inputs, cases[name].params, 4096)[0])


def test_a_planner_decision_is_a_training_call_on_a_fresh_tree(cases, solved):
    """(So the margins below cover the planner cases too.) planner.uct's roll-outs read a
    given tree, which training calls cannot: its one candidate per visit needs no margin."""
    c, want = cases["planner.dop"], _out(solved, "planner.dop")
    for k, one in enumerate(B._calls_of(c)):
        got = S.solve(one.inputs, one.params)[0]
        assert [got[f][0] for f in ("action", "explored", "calls")] == [
            want[f][k] for f in ("action", "explored", "calls")]


def test_every_eq3_choice_survives_a_last_bit_of_libm(cases):
    """A finite best score beats every other by more than 1e-9 relative, or ties it
    exactly with equal counts (the same bits whatever ln returns): B.robust, which the
    builder asks of every case; here on the committed ones, and it can say no."""
    assert all(B.robust(c) for c in cases.values())
    finite = [t for c in cases.values() for one in B._calls_of(c) if "policy.keys" not in
              one.inputs for *_, t in B._steps(one) if np.isfinite(t["scores"].max())]
    assert len(finite) > 10  # choices between visited candidates, where ln matters
    inf = -np.inf
    assert B.robust_choice(np.array([np.inf, 1.0, inf]), np.array([0, 3, 0]))
    assert B.robust_choice(np.array([2.0, 2.0, 1.0]), np.array([3, 3, 1]))  # equal counts
    assert not B.robust_choice(np.array([2.0, 2.0, 1.0]), np.array([3, 2, 1]))
    assert not B.robust_choice(np.array([2.0, 2.0 + 1e-12, inf]), np.array([3, 2, 0]))
    assert B.robust_choice(np.array([2.0, 2.0 + 1e-6, inf]), np.array([3, 2, 0]))


def test_the_tree_invariant_and_the_stored_rows(cases, solved):
    for name, c in cases.items():
        out = _out(solved, name)
        assert np.array_equal(out["tree.node_visits"], out["tree.eta"].sum(1)
                              + out["tree.node_terminations"]), name
        if c.params["mode"] == "calls":  # a tree never cleared holds only meaningful rows
            raw = solved[name][1]["tree"].arrays()
            _same({f"tree.{k}": v for k, v in raw.items()}, out)
        if c.params["mode"] == "calls" and "q.keys" in c.inputs and c.inputs["q.preloaded"].all():
            q_rows, qr_rows = B.rows_read(out, c.inputs, c.params, A)
            want = q_rows | (qr_rows if "qr.keys" not in c.inputs else set())
            assert set(c.inputs["q.keys"].tolist()) == want, name  # only the rows read


def test_the_cases_exercise_what_they_name(cases, solved):
    o = {n: _out(solved, n) for n in cases}
    p = {n: c.params for n, c in cases.items()}
    U = {n: c.inputs["U"] for n, c in cases.items()}
    # Eq. 2: extras drawn and not drawn; the offset matters
    steps = list(_steps(solved, "dop.probability"))
    extra = [t["mask"].sum() > admissible_mask(t["value"], p["dop.probability"]["lam"], 0.0,
                                               "probability").sum() for *_, t in steps]
    assert any(extra) and not all(extra)
    off = [t for *_, t in _steps(solved, "dop.offset")]
    assert any(not np.array_equal(t["mask"], admissible_mask(t["value"], 0.5, 0.0, "offset"))
               for t in off)
    # Eq. 3: unvisited ties by Q, then by u; +inf before a second visit; ln 1 = 0
    tied = [t for *_, t in _steps(solved, "ties_value") if (t["scores"] == np.inf).sum() > 1]
    assert any(len(set(t["value"][t["scores"] == np.inf].tolist())) > 1 for t in tied)
    ties_u = [t for *_, t in _steps(solved, "ties_u")]
    assert any((t["value"][t["scores"] == np.inf] == 1.0).sum() > 1 for t in ties_u)
    unv = [t for *_, t in _steps(solved, "unvisited")]
    assert all(t["eta"][t["action"]] == 0 for t in unv if (t["scores"] == np.inf).any())
    assert any(np.isfinite(t["scores"]).any() and (t["scores"] == np.inf).any() for t in unv)
    assert any(t["eta"].sum() == 1 and np.isfinite(t["scores"]).any()
               for *_, t in _steps(solved, "log_one"))
    assert any((t["eta"] * ~t["mask"]).sum() > 0 for *_, t in _steps(solved, "log_sum"))
    # the backup: M = 3 returns per step; a node twice on one path
    assert p["backup"]["M"] == 3 and o["backup"]["tree.eta"].max() >= 6
    rev = o["revisit"]["executed.states"] == o["revisit"]["executed.next_states"]
    assert rev.all(1)[0] and o["revisit"]["executed.actions"][0] == 0
    # terminals
    tr = o["terminal_root"]
    assert tr["action"][0] == -1 and tr["explored"][0] == 1 and tr["calls"][0] == 0
    assert 0 not in tr["executed.call"].tolist()
    td = o["terminal_descent"]
    assert td["executed.terminals"].any()
    for name in ("terminal_mask", "rollout_absorbing"):
        assert o[name]["rollouts.terminals"].any(), name
    # roll-outs: u == eps is greedy; qr's own argmax, which is not q's
    first = U["rollout_eps"][0, 0, 0, OFF::5][:p["rollout_eps"]["M"] * p["rollout_eps"][
        "rollout_cap"]]
    assert np.all(first == p["rollout_eps"]["rollout_eps"])
    qt = o["qr_table"]
    rows = cases["qr_table"].inputs
    greedy = dict(zip(rows["qr.keys"].tolist(), rows["qr.values"].argmax(1).tolist(),
                      strict=True))
    by_q = B.nav_q("sparse")(qt["rollouts.states"]).argmax(1)
    keys = NAV.keys(qt["rollouts.states"])
    took = [a == greedy.get(k) for a, k in zip(qt["rollouts.actions"].tolist(), keys.tolist(),
                                               strict=True)]
    assert sum(took) > 3 and any(t and a != b for t, a, b in zip(
        took, qt["rollouts.actions"].tolist(), by_q.tolist(), strict=True))
    # child: the latest sample (every executed step is noisy, unlike its expansion)
    cl = o["child_latest"]
    assert np.all(U["child_latest"][..., 3] == 0.0)
    differ = 0
    for (k, d, h, t), s, s2 in zip(_steps(solved, "child_latest"), cl["executed.states"],
                                   cl["executed.next_states"], strict=True):
        a, u = t["action"], U["child_latest"][k, d, h - 1]
        if t["expanded"][a]:
            exp, _, _ = NAV.step_batch_uniforms(s[None], [a], [[u[5 + 2 * a], u[6 + 2 * a]]])
            differ += not np.array_equal(exp[0], s2)
    assert differ >= 2
    # expansions' own noise: noisy expansions whose outcome the noise changes
    pe = cases["expansion_noise"].params
    nav3, noisy = sims.make("nav", noise=pe["noise"]), 0
    for (k, d, h, t), s in zip(_steps(solved, "expansion_noise"),
                               o["expansion_noise"]["executed.states"], strict=True):
        u = U["expansion_noise"][k, d, h - 1]
        for b in np.flatnonzero(t["expanded"]).tolist():
            if u[5 + 2 * b] < pe["noise"]:
                nxt, _, _ = nav3.step_batch_uniforms(s[None], [b], [[1.0, 0.0]])
                got, _, _ = nav3.step_batch_uniforms(s[None], [b], [[u[5 + 2 * b],
                                                                      u[6 + 2 * b]]])
                noisy += not np.array_equal(nxt[0], got[0])
    assert noisy >= 2
    # random-UCT: the root's candidate changes between visits
    roots = [t["mask"].argmax() for _, _, h, t in _steps(solved, "random_uct") if h == 1]
    assert len(set(roots)) > 1
    assert o["vanilla_uct"]["counters"][0, 0] > 100
    # persistent: the second root is a node of the first call
    per = o["persistent"]
    key = NAV.key(cases["persistent"].inputs["roots"][1])
    assert key in per["tree.node_key"][:per["explored"][0]].tolist()
    assert per["explored"][1] > per["explored"][0]
    # planners: a terminal decision; the root by visits differs from the root by mean
    assert o["planner.dop"]["action"][-1] == -1
    assert cases["planner.uct"].params["root"] == "visits" and "policy.keys" in \
        cases["planner.uct"].inputs


def test_the_later_cases_exercise_what_they_name(cases, solved):
    """fill_shared: no qr table, roll-out batches in q's table (labelled 0), and a qr table
    of its own would fill otherwise; planner.terminal: -1; fetch_terminal: the terminal
    step's V(s') = r / (1 - gamma) with r != 1 reaches the root's edge."""
    c, out = cases["fill_shared"], _out(solved, "fill_shared")
    assert "qr.keys" not in c.inputs and c.params["rollout"] == "q"
    assert set(out["fills.table"].tolist()) == {0} and B._shared_table_matters(c)
    assert _out(solved, "planner.terminal")["action"][-1] == -1
    assert _out(solved, "planner.terminal")["action"][0] >= 0
    c, out = cases["fetch_terminal"], _out(solved, "fetch_terminal")
    assert c.params["task"] == "fetch" and out["tree.node_state"].shape[1] == 5
    (e,) = np.flatnonzero(out["executed.terminals"])
    r, a, g = out["executed.rewards"][e], out["executed.actions"][e], c.params["gamma"]
    assert abs(r - 1.0) > 0.05 and out["tree.node_terminations"].sum() > 0
    V = r / (1 - g)
    sums = [t["G"][0] for *_, t in _steps(solved, "fetch_terminal") if t["t"]]
    assert sums == [V] and out["tree.edge_value_sum"][0, a] >= V


def test_a_case_refuses_inputs_it_cannot_solve(cases):
    c = cases["dop.probability"]
    short = {**c.inputs, "q.keys": c.inputs["q.keys"][1:], "q.values": c.inputs["q.values"][1:],
             "q.preloaded": c.inputs["q.preloaded"][1:]}
    with pytest.raises(OracleError, match="needs the row of key"):
        S.compute_search(short, c.params)
    with pytest.raises(OracleError, match="U has shape"):
        S.compute_search({**c.inputs, "U": c.inputs["U"][..., :-1]}, c.params)
    with pytest.raises(OracleError, match="mode must be"):
        S.compute_search(c.inputs, {**c.params, "mode": "both"})


def test_the_row_width_is_the_specs():
    assert K.row_width(A, 2, 4) == 5 + 2 * A + 5 * 2 * 4
