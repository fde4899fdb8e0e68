"""python -m refdop.reproduce: the mini-sweep, its report and figures, resume after a kill,
the grid's identity, the local executor's retries, and the claims' rules."""

import functools
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import time

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from refdop import algorithms
from refdop.reproduce import claims
from refdop.reproduce.cli import main
from refdop.reproduce.executors import LocalExecutor
from refdop.reproduce.grid import PAPER_ALGOS, TASKS, Unit, make_grid
from refdop.reproduce.stats import Series
from refdop.reproduce.store import Store
from refdop.reproduce.unit import run_unit

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PAPER = os.path.join(os.path.dirname(ROOT), "shared", "paper", "dop_aamas18.tex")
#: the tiny config of the mini-sweep: 2 seeds, 1 iteration, a few steps everywhere
MINI = ["--seeds", "2", "--iterations", "1", "--set", "T=2", "--set", "eval_episodes=2",
        "--set", "eval_horizon=3", "--set", "eval_descents=1", "--quiet"]


def rows(path):
    with open(path, encoding="utf-8") as fh:
        return [json.loads(ln) for ln in fh if ln.strip()]


def runs_of(path):
    """The deterministic content of a results file: (task, algo, seed, iteration) -> line
    without timing; fails on a duplicate."""
    out = {}
    for r in rows(path):
        key = (r["task"], r["algo"], r["seed"], r["iteration"])
        assert key not in out, f"duplicate line {key}"
        out[key] = {k: v for k, v in r.items() if k != "timing"}
    return out


def expected_keys():
    registered = set(algorithms.names())
    return {(t, a, s, 1) for t in TASKS for a in PAPER_ALGOS[t] if a in registered
            for s in (0, 1)}


@functools.cache
def baseline() -> str:
    """The uninterrupted local mini-sweep, run once per test session (its directory)."""
    out = os.path.join(tempfile.mkdtemp(prefix="refdop-repro-"), "base")
    assert main([*MINI, "--workers", "2", "--out", out]) == 0
    return out


# --- the mini-sweep ---------------------------------------------------------------------------
def test_mini_sweep_writes_every_run_figure_and_table():
    out = baseline()
    assert set(runs_of(os.path.join(out, "results.jsonl"))) == expected_keys()
    for t in TASKS:
        for kind in ("rewards", "states"):
            assert os.path.getsize(os.path.join(out, "figures", f"{t}_{kind}.png")) > 10_000
    ck = {n for n in os.listdir(os.path.join(out, "checkpoints")) if n.endswith(".npz")}
    assert ck == {f"{t}-{a}-seed{s}.npz" for t, a, s, _ in expected_keys()
                  if algorithms.get(a).learns}
    assert {f"{t}-dop-seed{s}.npz" for t in TASKS for s in (0, 1)} <= ck
    text = open(os.path.join(out, "REPRODUCTION.md"), encoding="utf-8").read()
    for t in TASKS:
        assert f"](figures/{t}_rewards.png)" in text and f"](figures/{t}_states.png)" in text
    assert "CPU(s)" in text and "wall time of this invocation" in text
    # every task table: one row per algorithm run, the required cells all numbers
    for t in TASKS:
        section = text.split(f"### {t} ")[1].split("###")[0].split("## The paper")[0]
        table = [ln for ln in section.splitlines() if ln.startswith("| ")][1:]
        ran = [a for a in PAPER_ALGOS[t] if a in algorithms.names()]
        assert [c.split(" | ")[0].strip("| ") for c in table] == [algorithms.label(a)
                                                                 for a in ran]
        for line in table:
            cells = [c.strip() for c in line.strip("|").split("|")]
            planner, policy, states, ratio = cells[2], cells[3], cells[5], cells[6]
            for cell in (planner, policy, states):
                assert re.fullmatch(r"-?\d+(\.\d+)? ± \d+(\.\d+)?", cell), (t, line)
            assert re.fullmatch(r"\d+\.\d\d", ratio), (t, line)
    claim_rows = [ln for ln in text.split("## The paper's claims")[1].splitlines()
                  if ln.startswith("| nav") or ln.startswith("| fetch")
                  or ln.startswith("| handover")]
    assert len(claim_rows) == len(claims.CLAIMS)
    verdicts = set(claims.VERDICTS.values())
    assert all(any(f"**{v}**" in r for v in verdicts) for r in claim_rows)


def test_a_finished_sweep_runs_nothing_again(tmp_path):
    out = tmp_path / "again"
    shutil.copytree(baseline(), out)
    before = (out / "results.jsonl").read_bytes()
    assert main([*MINI, "--workers", "1", "--out", str(out)]) == 0
    assert (out / "results.jsonl").read_bytes() == before
    last = rows(out / "invocations.jsonl")[-1]
    assert last["ran"] == 0 and last["resumed"] == len(expected_keys())


def test_kill_mid_sweep_then_resume_loses_and_duplicates_nothing(tmp_path):
    out = tmp_path / "killed"
    args = [*MINI, "--tasks", "nav", "--workers", "2", "--out", str(out)]
    proc = subprocess.Popen([sys.executable, "-m", "refdop.reproduce", *args], cwd=ROOT,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True)  # its own group: killed as one
    res = out / "results.jsonl"
    deadline = time.time() + 120
    try:
        while time.time() < deadline and proc.poll() is None:
            if res.exists() and res.read_bytes().count(b"\n") >= 1:
                os.killpg(proc.pid, signal.SIGKILL)  # the client and its workers at once
                break
            time.sleep(0.005)
    finally:
        proc.wait(timeout=60)
    assert proc.returncode == -signal.SIGKILL, "the sweep ended before it could be killed"
    nav = {k: v for k, v in runs_of(os.path.join(baseline(), "results.jsonl")).items()
           if k[0] == "nav"}
    assert 1 <= len(rows(res)) < len(nav)
    with open(res, "a", encoding="utf-8") as fh:  # and a write torn by the kill
        fh.write('{"task": "nav", "algo": "do')
    assert main(args) == 0
    assert runs_of(res) == nav


def test_another_grid_in_the_same_directory_is_refused(tmp_path, capsys):
    out = tmp_path / "grid"
    shutil.copytree(baseline(), out)
    assert main([*MINI, "--set", "H=3", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "holds another nav grid (config H: 4 vs 3)" in err
    # more seeds of the same grid join it: only the new runs are done
    assert main([*MINI, "--tasks", "nav", "--algos", "random-uct", "--seeds", "3",
                 "--workers", "1", "--out", str(out)]) == 0
    new = set(runs_of(out / "results.jsonl")) - expected_keys()
    assert new == {("nav", "random-uct", 2, 1)}


@pytest.mark.parametrize("args, needle", [
    (["--tasks", "maze"], "unknown task 'maze'"),
    (["--algos", "dpo"], "unknown algo 'dpo'"),
    (["--algos", "dop", "dop"], "--algos lists 'dop' twice"),
    (["--seeds", "0"], "--seeds must be an integer >= 1, got 0"),
    (["--workers", "0"], "--workers must be an integer >= 1, got 0"),
    (["--retries", "-1"], "--retries must be an integer >= 0, got -1"),
    (["--set", "H=0"], "H must be an integer >= 1, got 0"),
])
def test_bad_input_is_one_line_and_exit_2(args, needle, tmp_path, capsys):
    assert main([*args, "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err
    assert needle in err and err.count("\n") == 1


def test_scheduler_without_distributed_names_the_extra(monkeypatch, tmp_path, capsys):
    monkeypatch.setitem(sys.modules, "distributed", None)  # import distributed -> ImportError
    assert main(["--scheduler", "tcp://127.0.0.1:1", "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and 'pip install -e ".[cluster]"' in err


def test_paper_algorithms_not_registered_are_skipped_others_refused():
    grid = make_grid(["handover"], ["dop", "qcp", "dqn"], seeds=1)
    registered = set(algorithms.names())
    assert grid.algos["handover"] == tuple(a for a in ("dop", "qcp", "dqn") if a in registered)
    assert set(grid.skipped["handover"]) == {"qcp", "dqn"} - registered


# --- the unit of work and the store -----------------------------------------------------------
def test_a_resumed_partial_run_appends_only_its_missing_lines(tmp_path):
    config = make_grid(["nav"], ["dop"], 1, sets=["T=2", "eval_episodes=2", "eval_horizon=3",
                                                  "eval_descents=1"], iterations=2).configs
    unit = Unit("nav", "dop", 0, config["nav"])
    result = run_unit(unit)
    assert len(result.lines) == 2 and result.checkpoint[:2] == b"PK"  # an .npz (zip)
    store = Store(str(tmp_path))
    store.prepare()
    store.results.append(result.lines[0])  # killed after the first line of the run
    stored = store.load()[unit.key]
    assert not store.finished(unit, stored, checkpoints=True)
    assert store.save(result, stored) == 1
    assert [r["iteration"] for r in rows(store.results.path)] == [1, 2]
    assert store.finished(unit, store.load()[unit.key], checkpoints=True)
    # a stored line that the re-run does not reproduce is refused
    other = run_unit(Unit("nav", "dop", 1, config["nav"]))
    bad = type(result)(unit, other.lines, None, 0.0, "x")
    with pytest.raises(Exception, match="differs from the stored line"):
        store.save(bad, store.load()[unit.key])


def _die_once(marker):
    """Kill this worker process the first time (no marker yet); then return normally."""
    if not os.path.exists(marker):
        open(marker, "w").close()
        os._exit(1)
    return os.path.basename(marker)


def _fail(x):
    raise ValueError(f"bad unit {x}")


def test_local_executor_retries_a_unit_whose_worker_died(tmp_path):
    marker = str(tmp_path / "died")
    got = list(LocalExecutor(1, retries=1).run(_die_once, [marker]))
    assert [(o.item, o.value, o.error) for o in got] == [(marker, "died", None)]
    os.remove(marker)
    got = list(LocalExecutor(1, retries=0).run(_die_once, [marker]))
    assert got[0].error == "its worker process died 1 times"
    got = list(LocalExecutor(2).run(_fail, [1, 2]))
    assert sorted(o.error for o in got) == ["ValueError: bad unit 1", "ValueError: bad unit 2"]


# --- the claims ---------------------------------------------------------------------------------
def fake(algo, rewards, states, success=None):
    """A Series of final-iteration numbers: rewards[seed] and states[seed], 1 iteration."""
    r = np.asarray(rewards, float).reshape(-1, 1)
    nan = np.full_like(r, np.nan)
    succ = nan if success is None else np.asarray(success, float).reshape(-1, 1)
    data = dict(reward=r, policy=r, states=np.asarray(states, float).reshape(-1, 1), new=nan,
                floor=nan, planner_states=nan, planner_sim_calls=nan, success=succ)
    return Series("nav", algo, tuple(range(len(r))), data, np.zeros(len(r)))


def test_rules_on_hand_made_numbers():
    a, b = fake("dop", [10, 12], [55, 55]), fake("vanilla-uct", [11, 13], [100, 100])
    assert claims.comparable(a, b).level == 2  # |11 - 12| = 1 <= pooled std 1
    assert claims.comparable(a, fake("x", [12, 14], [1, 1])).level == 1  # 2 <= 2 * 1
    assert claims.comparable(a, fake("x", [15, 17], [1, 1])).level == 0
    assert claims.fewer_by_about(a, b, 0.45).level == 2  # 45% fewer
    assert claims.fewer_by_about(fake("d", [1], [20]), b, 0.45).level == 1  # 80%: fewer
    assert claims.fewer_by_about(fake("d", [1], [120]), b, 0.45).level == 0
    assert claims.more_by_about(fake("v", [1], [165]), b, 0.65).level == 2
    assert claims.slightly_fewer(fake("q", [1], [90]), b).level == 2
    assert claims.similar_states(fake("q", [1], [115]), b).level == 2
    assert claims.similar_states(fake("q", [1], [170]), b).level == 0
    assert claims.higher(b, a).level == 1 and claims.higher(a, b).level == 0
    assert claims.fails_early(fake("dqn", [1, 1], [1, 1], success=[0.2, 0.4])).level == 2
    assert claims.fails_early(fake("dqn", [1, 1], [1, 1], success=[0.9, 0.7])).level == 0


def test_a_claim_whose_algorithms_did_not_run_is_not_tested():
    v = claims.judge(claims.CLAIMS[1], {"dop": fake("dop", [1], [1])})
    assert v.level is None and v.verdict == "not tested"
    assert algorithms.label("qcp") in v.why


means = st.floats(-100, 100, allow_nan=False)
stds = st.floats(0, 10, allow_nan=False)


@given(ma=means, mb=means, sa=stds, sb=stds)
def test_comparable_is_symmetric_and_higher_antisymmetric(ma, mb, sa, sb):
    a, b = fake("a", [ma - sa, ma + sa], [1, 1]), fake("b", [mb - sb, mb + sb], [1, 1])
    assert claims.comparable(a, b).level == claims.comparable(b, a).level
    if claims.higher(a, b).level > 0:
        assert claims.higher(b, a).level == 0


@given(st.lists(st.sampled_from([0, 1, 2]), min_size=1, max_size=5))
def test_combine_is_reproduced_only_when_every_check_is(levels):
    v = claims.combine(levels)
    assert (v == 2) == all(x == 2 for x in levels)
    assert (v == 0) == all(x == 0 for x in levels)


@pytest.mark.skipif(not os.path.exists(PAPER), reason="the paper's source is not beside the repo")
def test_the_claims_quote_the_paper_verbatim():
    tex = " ".join(open(PAPER, encoding="utf-8").read().split())
    for c in claims.CLAIMS:
        assert " ".join(c.words.split()) in tex, c.words[:60]
        assert "\\" not in claims.detex(c.words) and "$" not in claims.detex(c.words)
