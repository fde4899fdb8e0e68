"""Seeds in parallel: `refdop.run` on worker processes gives the results of `--workers 1`
(timing aside), writes them in a fixed order, loses and duplicates nothing when killed and
resumed; each run's memory is estimated once, and no line is parsed after it is made."""

import json
import os
import subprocess
import sys
import time

import numpy as np
import pytest
from faulthelp import ROOT, by_key, cli, rows, without_timing

from refdop.experiment import memory
from refdop.nn.checkpoint import load_checkpoint
from refdop.run import main as run
from refdop.storage import jsonio

SWEEP = ["nav", "--algo", "dop,vanilla-uct", "--iterations", "2", "--seeds", "3",
         "--set", "T=2", "--set", "eval_episodes=2", "--set", "eval_horizon=5",
         "--set", "eval_descents=1", "--quiet"]


def _order(path) -> list[tuple]:
    return [(r["algo"], r["seed"], r["iteration"]) for r in rows(path)]


def test_two_workers_give_the_results_of_one(tmp_path):
    one, two, again = tmp_path / "one", tmp_path / "two", tmp_path / "again"
    assert run([*SWEEP, "--workers", "1", "--out", str(one)]) == 0
    assert run([*SWEEP, "--workers", "2", "--out", str(two)]) == 0
    assert by_key(one / "results.jsonl") == by_key(two / "results.jsonl")
    # the parallel order is (algo, seed, iteration), whatever finished first
    want = [(a, s, i) for a in ("dop", "vanilla-uct") for s in (0, 1, 2) for i in (1, 2)]
    assert _order(two / "results.jsonl") == want
    assert run([*SWEEP, "--workers", "2", "--out", str(again)]) == 0
    assert without_timing(again / "results.jsonl") == without_timing(two / "results.jsonl")
    for s in (0, 1, 2):  # the same networks, byte for byte, with the same identity
        assert (one / f"qnet-seed{s}.npz").read_bytes() == (two / f"qnet-seed{s}.npz").read_bytes()


def _lines(path) -> int:
    return path.read_bytes().count(b"\n") if path.exists() else 0


@pytest.mark.benchmark
def test_a_kill_then_a_resume_with_two_workers_loses_and_duplicates_nothing(tmp_path):
    args = ["nav", "--iterations", "3", "--seeds", "3", "--set", "T=2", "--set",
            "eval_episodes=2", "--set", "eval_horizon=5", "--workers", "2", "--quiet"]
    ref, part = tmp_path / "ref", tmp_path / "part"
    assert run([*args, "--out", str(ref)]) == 0
    res = part / "results.jsonl"
    for want in (4,):  # mid-run of seed 1, seed 0 written, seed 2 queued
        proc = subprocess.Popen([sys.executable, "-m", "refdop.run", *args, "--out",
                                 str(part)], cwd=ROOT, stdout=subprocess.DEVNULL,
                                stderr=subprocess.PIPE, text=True)
        deadline = time.time() + 300
        while proc.poll() is None and time.time() < deadline and _lines(res) < want:
            time.sleep(0.002)
        proc.kill()  # the client only: its workers die with it
        proc.communicate(timeout=60)
        assert proc.returncode == -9, "the sweep ended before it could be killed"
        assert 0 < _lines(res) < 9
    p = cli("refdop.run", *args, "--out", str(part), timeout=600)
    assert p.returncode == 0, p.stderr
    assert without_timing(res) == without_timing(ref / "results.jsonl")
    for s in range(3):
        a, _, _ = load_checkpoint(ref / f"qnet-seed{s}.npz")
        b, _, _ = load_checkpoint(part / f"qnet-seed{s}.npz")
        for k, v in a.params.items():
            np.testing.assert_array_equal(b.params[k], v)
    assert not [q.name for q in part.iterdir() if ".tmp" in q.name]


@pytest.mark.benchmark
def test_the_table_is_printed_as_the_seeds_finish(tmp_path, capsys):
    assert run([*SWEEP[:-1], "--workers", "2", "--out", str(tmp_path / "t")]) == 0
    out = capsys.readouterr().out
    table = [r for r in map(str.split, out.splitlines()) if len(r) > 1 and r[1].isdigit()]
    assert [(r[0], r[1]) for r in table] == [("DOP", "1"), ("DOP", "2"),
                                             ("vanilla-UCT", "1"), ("vanilla-UCT", "2")]
    assert "6 run(s) on 2 worker processes" in out


@pytest.mark.benchmark
@pytest.mark.parametrize("workers", ["1", "2"])
def test_the_memory_is_estimated_once_per_algorithm(tmp_path, monkeypatch, workers):
    calls = []
    real = memory.estimate

    def counted(config, sim, algo="dop", *a, **k):
        calls.append(algo)
        return real(config, sim, algo, *a, **k)

    monkeypatch.setattr(memory, "estimate", counted)
    assert run([*SWEEP, "--workers", workers, "--out", str(tmp_path / "m")]) == 0
    assert sorted(calls) == ["dop", "vanilla-uct"]  # 6 runs, one estimate per algorithm


@pytest.mark.benchmark
def test_no_line_is_parsed_after_it_is_made(tmp_path, monkeypatch):
    parsed = []
    real_loads, real_json = jsonio.loads, json.loads

    def watch(fn):
        def f(text, *a, **k):
            if isinstance(text, (str, bytes)) and b'"digest"' in (
                    text if isinstance(text, bytes) else text.encode()):
                parsed.append(text)
            return fn(text, *a, **k)
        return f

    monkeypatch.setattr(jsonio, "loads", watch(real_loads))
    monkeypatch.setattr(json, "loads", watch(real_json))
    assert run([*SWEEP, "--workers", "1", "--out", str(tmp_path / "p")]) == 0
    assert parsed == []
    assert len(rows(os.path.join(tmp_path, "p", "results.jsonl"))) == 12


def test_the_kernels_compile_in_two_halves_only_when_the_runs_share_both():
    from refdop.experiment.seeds import Compile, compile_items

    both = [Compile("network", "nav"), Compile("search", "nav")]
    assert compile_items("nav", {"dop"}, 2, 10) == both
    assert compile_items("nav", {"dqn", "vanilla-uct"}, 2, 2) == both
    assert compile_items("nav", {"dop"}, 1, 10) == []  # one worker: nothing side by side
    assert compile_items("nav", {"dop"}, 2, 1) == []  # one run
    assert compile_items("nav", {"vanilla-uct", "random-uct"}, 2, 10) == []  # no network
    assert compile_items("nav", {"dqn"}, 2, 10) == []  # no search


@pytest.mark.parametrize("part", ["network", "search"])
def test_each_half_runs_on_every_task(part):
    from refdop.experiment.kernels import compile_part

    for task in ("nav", "fetch", "handover"):
        compile_part(part, task)


def test_the_figure_import_meanwhile_imports_or_leaves_the_failure():
    import sys

    from refdop.experiment.sweep import _import_meanwhile

    sys.modules.pop("colorsys", None)
    _import_meanwhile("colorsys").join()
    assert "colorsys" in sys.modules
    _import_meanwhile("refdop.no_such_module").join()  # no exception escapes the thread


def test_the_fork_server_can_start_before_the_pool():
    """run.py starts the fork server before its own set-up; the pool then uses it."""
    import multiprocessing.forkserver as fs

    from refdop.experiment.executors import LocalExecutor, start_fork_server

    start_fork_server()
    if "forkserver" in __import__("multiprocessing").get_all_start_methods():
        assert fs._forkserver._forkserver_pid is not None
    done = {o.item: o.value for o in LocalExecutor(2, 0).run(abs, [-1, -2])}
    assert done == {-1: 1, -2: 2}
