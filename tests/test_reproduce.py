"""python -m refdop.reproduce: the mini-sweep, its report and figures, resume after a kill,
the grid's identity, the local executor's retries, and the claims' rules."""

import functools
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import time

import pytest
from faulthelp import by_key as runs_of  # (task, algo, seed, iteration) -> line, no timing
from faulthelp import rows

from refdop import algorithms
from refdop.errors import RefdopError
from refdop.experiment.executors import LocalExecutor
from refdop.experiment.unit import Unit, run_unit
from refdop.reproduce import claims
from refdop.reproduce.cli import main
from refdop.reproduce.grid import TASKS, make_grid
from refdop.reproduce.store import Store

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PAPER = os.path.join(os.path.dirname(ROOT), "shared", "paper", "dop_aamas18.tex")
#: the tiny config of the mini-sweep: 2 seeds, 1 iteration, a few steps everywhere
MINI = ["--seeds", "2", "--iterations", "1", "--set", "T=2", "--set", "eval_episodes=2",
        "--set", "eval_horizon=3", "--set", "eval_descents=1", "--set", "eval_budgets=1,2",
        "--quiet"]


def expected_keys():
    registered = set(algorithms.names())
    return {(t, a, s, 1) for t in TASKS for a in algorithms.grid_algos(t) if a in registered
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
        lines = section.splitlines()  # the first table: the final iteration's
        first = next(k for k, ln in enumerate(lines) if ln.startswith("| "))
        end = next((k for k in range(first, len(lines)) if not lines[k].startswith("|")),
                   len(lines))
        table = [ln for ln in lines[first:end] if ln.startswith("| ")][1:]
        ran = list(algorithms.grid_algos(t))
        assert [c.split(" | ")[0].strip("| ") for c in table] == [algorithms.label(a)
                                                                 for a in ran]
        paper = {algorithms.label(a) for a in algorithms.paper_algos(t)}
        for line in table:
            cells = [c.strip() for c in line.strip("|").split("|")]
            if cells[0] not in paper:  # a reference planner has no policy or tree of its own
                continue
            planner, policy, states, ratio = cells[2], cells[3], cells[5], cells[6]
            for cell in (planner, policy, states):
                assert re.fullmatch(r"-?\d+(\.\d+)? ± \d+(\.\d+)?", cell), (t, line)
            assert re.fullmatch(r"\d+\.\d\d", ratio), (t, line)
    summary = text.split("## The paper's claims")[1].split("### The parts")[0]
    claim_rows = [ln for ln in summary.splitlines()
                  if ln.startswith("| nav") or ln.startswith("| fetch")
                  or ln.startswith("| handover")]
    assert len(claim_rows) == len(claims.CLAIMS)
    verdicts = set(claims.VERDICTS)
    assert all(any(f"**{v}**" in r for v in verdicts) for r in claim_rows)


def test_a_finished_sweep_runs_nothing_again(tmp_path):
    out = tmp_path / "again"
    shutil.copytree(baseline(), out)
    before = (out / "results.jsonl").read_bytes()
    assert main([*MINI, "--workers", "1", "--out", str(out)]) == 0
    assert (out / "results.jsonl").read_bytes() == before
    last = rows(out / "invocations.jsonl")[-1]
    assert last["ran"] == 0 and last["resumed"] == len(expected_keys())


@pytest.mark.benchmark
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


def test_the_grid_runs_what_it_is_asked_and_refuses_an_unknown_algorithm():
    grid = make_grid(["handover"], ["dop", "qcp", "dqn"], seeds=1)
    assert grid.algos["handover"] == ("dop", "qcp", "dqn")
    with pytest.raises(RefdopError, match="unknown algo 'nope'"):
        make_grid(["nav"], ["dop", "nope"], seeds=1)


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


# --- the claims (their rules: tests/test_claims.py) -------------------------------------------
@pytest.mark.skipif(not os.path.exists(PAPER), reason="the paper's source is not beside the repo")
def test_the_claims_quote_the_paper_verbatim():
    tex = " ".join(open(PAPER, encoding="utf-8").read().split())
    for c in claims.CLAIMS:
        assert " ".join(c.words.split()) in tex, c.words[:60]
        assert "\\" not in claims.detex(c.words) and "$" not in claims.detex(c.words)
