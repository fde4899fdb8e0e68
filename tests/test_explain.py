"""refdop.explain: the numbers on the page are the search's and the UPDATE's own.

The page of one search call is parsed back (its JSON block) and compared with the same run
through the real harness (Run.iterations, evaluation included) with tracing off: tracing,
the replay and the recording wrappers must not change a bit of what the run computes.
"""

import copy
import dataclasses
import json
import os
import re
import subprocess
import sys

import numpy as np
import pytest

from refdop import config as cfg
from refdop.experiment.harness import Run, make_sim
from refdop.explain import explain, write_html
from refdop.explain.__main__ import main
from refdop.explain.data import unjson
from refdop.explain.markdown import write_markdown
from refdop.explain.record import q_of
from refdop.explain.replay import ReplayError, replay
from refdop.search import admissible_mask
from refdop.search import tree as T
from refdop.values import terminal_value

TASK, SEED, IT, STEP = "nav", 1, 2, 2
OVR = ["T=3", "eval_episodes=2", "eval_horizon=3", "descents=2"]
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def parse(html: str) -> dict:
    m = re.search(r'<script type="application/json" id="refdop-data">(.*?)</script>', html, re.S)
    return unjson(json.loads(m.group(1).replace("<\\/", "</")))


@pytest.fixture(scope="module")
def page(tmp_path_factory):
    w = explain(TASK, SEED, IT, STEP, OVR)
    path = write_html(w, str(tmp_path_factory.mktemp("explain")))
    with open(path, encoding="utf-8") as fh:
        html = fh.read()
    return w, html, parse(html)


@pytest.fixture(scope="module")
def direct():
    """The same run through Run.iterations, untraced: the STEP-th call of iteration IT
    (collect makes exactly T calls per iteration), the tree after it, the UPDATE's outcome."""
    c = cfg.with_overrides(cfg.preset(TASK), OVR)
    sim = make_sim(TASK, c)
    run = Run(sim, c, SEED, "dop")
    search, learner = run.algorithm.search, run.algorithm.learner
    original, step, seen = search.run, sim.step, {}
    target = (IT - 1) * c.T + STEP

    def run_and_keep(s_t, lam, rng, **kw):
        seen["n"] = seen.get("n", 0) + 1
        n_data = len(learner.data)
        result = original(s_t, lam, rng, **kw)
        if seen["n"] == target:
            seen.update(s_t=np.array(s_t), lam=lam, result=result, data_before=n_data,
                        before=seen["step"], tree=copy.deepcopy(search.tree),
                        q=learner.q_fn(np.array(s_t)[None])[0])
        return result

    def step_and_keep(s, a, rng):
        seen["step"] = (np.array(s).tolist(), int(a))
        return step(s, a, rng)

    search.run, sim.step = run_and_keep, step_and_keep
    for rec in run.iterations():
        if rec.iteration == IT:
            seen.update(metrics=rec.metrics, q_after=q_of(learner.net, sim, seen["s_t"]))
            break
    return c, seen


def test_the_call_is_the_runs_call(page, direct):
    _, _, d = page
    c, seen = direct
    assert d["state"]["s_t"] == seen["s_t"].tolist()
    assert d["meta"]["lam"] == seen["lam"]
    np.testing.assert_array_equal(d["q"]["theta"], seen["q"])
    ex, mine = seen["result"].executed, d["executed"]
    for name in ("states", "actions", "rewards", "next_states", "terminals"):
        np.testing.assert_array_equal(np.array(mine[name]), getattr(ex, name), err_msg=name)
    assert [s["action"] for s in d["steps"]] == ex.actions.tolist()
    assert (d["state"]["before"]["s"], d["state"]["before"]["a"]) == seen["before"]
    assert mine["data_before"] == seen["data_before"]
    assert mine["data_after"] == seen["data_before"] + len(ex)


def test_every_step_is_eq2_and_eq3_of_the_code(page, direct):
    _, _, d = page
    c, seen = direct
    U = seen["result"].uniforms
    for s in d["steps"]:
        u = U[s["d"], s["h"] - 1]
        value, eta = np.array(s["value"]), np.array(s["eta"], np.int64)
        assert (s["eq2"]["u_extra"], s["eq2"]["u_pick"], s["u_tie"]) == (u[0], u[1], u[2])
        mask = admissible_mask(value, d["meta"]["lam"], c.eps_A, c.eps_mode, u[0], u[1])
        np.testing.assert_array_equal(s["mask"], mask)
        np.testing.assert_array_equal(s["scores"], T.ucb_scores(value, eta, mask, c.C))
        score = np.array(s["scores"])
        for a, b in enumerate(s["bonus"]):
            assert (b is None) == (not mask[a])
            if b is not None:
                assert b == (np.inf if eta[a] == 0 else score[a] - value[a])


def test_rollouts_and_backup_add_up(page, direct):
    _, _, d = page
    c, _ = direct
    g = c.gamma
    for s in d["steps"]:
        for ro, G in zip(s["rollouts"], s["G"], strict=True):
            disc = g ** np.arange(ro["steps"])
            want = float(disc @ np.array(ro["rewards"]))
            if ro["terminal"]:
                want += g ** ro["steps"] * terminal_value(ro["rewards"][-1], g, True)
            assert ro["G"] == G and np.isclose(G, want, rtol=1e-12)
        last = s["backup"][-1]
        np.testing.assert_allclose(last["returns"], last["reward"] + g * np.array(s["G"]),
                                   rtol=1e-12)
        assert all(b["eta_after"] == b["eta_before"] + c.M for b in s["backup"])


def test_the_last_tree_is_the_runs_tree(page, direct):
    _, _, d = page
    _, seen = direct
    tree = seen["tree"]
    nodes = d["frames"][-1]["tree"]["nodes"]
    assert nodes
    for n, info in nodes.items():
        n = int(n)
        assert info["visits"] == tree.node_visits[n]
        assert info["value_sum"] == tree.node_value_sum[n]
        if "eta" in info:
            np.testing.assert_array_equal(info["eta"], tree.eta[n])
            np.testing.assert_array_equal(info["edge_sum"], tree.edge_value_sum[n])
            np.testing.assert_array_equal(info["candidate"], tree.candidate[n])
            np.testing.assert_array_equal(info["edge_mean"],
                                          T.mean_values(tree.eta[n], tree.edge_value_sum[n]))


def test_the_update_is_the_runs_update(page, direct):
    _, _, d = page
    _, seen = direct
    u = d["update"]
    np.testing.assert_array_equal(u["q_after"], seen["q_after"])
    np.testing.assert_array_equal(u["q_before"], d["q"]["theta"])
    assert u["loss"] == seen["metrics"]["loss"] and u["n_data"] == seen["metrics"]["dataset"]
    assert u["steps"] == u["passes"] * u["steps_per_pass"] == len(u["losses"])
    b = u["batch"]
    live = ~np.array(b["terminals"])
    y = np.array(b["y"])
    np.testing.assert_array_equal(y[live], (np.array(b["rewards"]) + 0.8 * np.array(
        b["next_max"]))[live])
    loss0 = 0.5 * np.mean((np.array(b["q_sa"]) - y) ** 2)
    assert np.isclose(loss0, u["losses"][0], rtol=1e-5)


def test_a_replay_that_disagrees_is_refused(page):
    w, _, _ = page
    call = w.recording.call
    U = call.result.uniforms.copy()
    U[:, :, 5 + 2 * w.recording.sim.n_actions:] = 0.0  # other roll-out draws
    bad = dataclasses.replace(call, result=dataclasses.replace(call.result, uniforms=U))
    with pytest.raises(ReplayError, match="differs"):
        replay(w.recording.sim, bad)


def test_the_page_is_self_contained_and_complete(page):
    _, html, d = page
    assert len(html.encode()) < 5 * 2 ** 20
    assert not re.search(r"https?://", html)
    for attr in re.findall(r'\b(?:src|href)="([^"]*)"', html):
        assert attr.startswith(("data:image/png;base64,", "#")), attr[:40]
    assert "<link" not in html and "<iframe" not in html
    for pid in ("panel-state", "panel-q", "panel-eq2", "panel-descents", "panel-tree",
                "panel-executed", "panel-update"):
        assert f'id="{pid}"' in html
    n_frames = len(d["frames"])
    assert n_frames == 1 + len(d["steps"]) == 1 + 2 * 4
    assert html.count('class="frame"') == 2 * n_frames
    assert html.count("<svg class=\"tree\"") == n_frames


def test_handover_markdown_twin_and_update_each_step(tmp_path):
    w = explain("handover", 0, 1, 2, ["T=2", "H=2", "update=step"])
    d = w.data
    assert d["q"]["star"] is None and d["update"]["steps"] > 0
    assert d["update"]["q_before"] != d["update"]["q_after"]
    path = write_markdown(w, str(tmp_path))
    with open(path, encoding="utf-8") as fh:
        text = fh.read()
    links = re.findall(r"\]\((walkthrough-handover/[^)]+)\)", text)
    assert "walkthrough-handover/data.json" in links and len(links) > 6
    for link in links:
        assert os.path.getsize(tmp_path / link) > 0
    with open(tmp_path / "walkthrough-handover" / "data.json", encoding="utf-8") as fh:
        assert json.load(fh) == d


@pytest.mark.parametrize("argv, word", [
    (["nav", "--iteration", "0"], "--iteration must be an integer in [1, 10]"),
    (["nav", "--iteration", "11"], "--iteration must be an integer in [1, 10]"),
    (["fetch", "--iteration", "8"], "--iteration must be an integer in [1, 7]"),
    (["nav", "--step", "11"], "--step must be an integer in [1, 10]"),
    (["nav", "--set", "T=3", "--step", "4"], "--step must be an integer in [1, 3]"),
    (["nav", "--step", "x"], "invalid int value"),
    (["nav", "--set", "H=0"], "H must be"),
])
def test_bad_input_is_one_line(argv, word, capsys):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and word in err and "Traceback" not in err


def test_unknown_task_exits_2():
    p = subprocess.run([sys.executable, "-m", "refdop.explain", "chess"], capture_output=True,
                       text=True, cwd=ROOT, timeout=120)
    assert p.returncode == 2 and p.stdout == ""
    assert p.stderr.strip() == ("error: unknown task 'chess'; choose one of nav, fetch, "
                                "handover") and p.stderr.count("\n") == 1
