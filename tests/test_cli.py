"""The command line: outputs, errors, resume, determinism, --help."""

import json
import os
import signal
import subprocess
import sys
import time

import pytest

from refdop import config as cfg
from refdop.run import main

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def cli(*args, timeout=300):
    return subprocess.run([sys.executable, "-m", "refdop.run", *args], capture_output=True,
                          text=True, timeout=timeout, cwd=ROOT)


def rows(path):
    with open(path, encoding="utf-8") as fh:
        return [json.loads(ln) for ln in fh if ln.strip()]


def without_timing(path):
    return [{k: v for k, v in r.items() if k != "timing"} for r in rows(path)]


def test_small_run_writes_results_figure_and_checkpoints(tmp_path):
    out = tmp_path / "run"
    p = cli("nav", "--iterations", "2", "--seeds", "2", "--out", str(out))
    assert p.returncode == 0, p.stderr
    r = rows(out / "results.jsonl")
    assert len(r) == 4
    assert {(x["seed"], x["iteration"]) for x in r} == {(0, 1), (1, 1), (0, 2), (1, 2)}
    for x in r:
        assert x["task"] == "nav" and x["algo"] == "dop" and x["version"]
        assert x["config"] == {**cfg.to_dict(cfg.preset("nav")), "iterations": 2}
        for k in ("reward", "success", "states_explored", "states_new", "dataset", "loss",
                  "nodes_expanded", "sim_calls"):
            assert k in x["metrics"]
        assert set(x["timing"]) >= {"search", "train", "eval_policy", "eval_planner", "total"}
    assert (out / "figure.png").stat().st_size > 10_000
    assert (out / "qnet-seed0.npz").exists() and (out / "qnet-seed1.npz").exists()
    assert "Summary" in p.stdout and "reward" in p.stdout


@pytest.mark.parametrize("args, needle", [
    (["maze"], "unknown task 'maze'"),
    (["nav", "--set", "H=0"], "H must be an integer >= 1, got 0"),
    (["nav", "--set", "gamma=high"], "gamma must be a number in [0, 1), got 'high'"),
    (["nav", "--set", "bogus=1"], "unknown config key 'bogus'"),
    (["nav", "--set", "H"], "--set expects key=value"),
    (["nav", "--algo", "alphazero"], "unknown algo 'alphazero'"),
    (["nav", "--seeds", "0"], "--seeds must be an integer >= 1"),
    (["nav", "--iterations", "x"], "invalid int value"),
])
def test_bad_input_one_line_exit_2(args, needle, capsys):
    assert main(args) == 2
    err = capsys.readouterr().err
    assert needle in err and err.count("\n") == 1 and "Traceback" not in err


def test_bad_input_in_a_subprocess_has_no_traceback():
    p = cli("nav", "--set", "M=-1")
    assert p.returncode == 2
    assert p.stderr.strip() == "refdop: error: M must be an integer >= 1, got -1"


def test_unwritable_out_dir(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("not a directory")
    assert main(["nav", "--out", str(blocker / "sub")]) == 2
    assert "cannot write to --out" in capsys.readouterr().err


def test_corrupt_results_file(tmp_path, capsys):
    out = tmp_path / "run"
    out.mkdir()
    (out / "results.jsonl").write_text('{"task": "nav"\n')
    assert main(["nav", "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "results.jsonl:1: corrupt results line" in err and err.count("\n") == 1


@pytest.mark.benchmark
def test_other_config_in_out_dir_is_refused(tmp_path, capsys):
    out = str(tmp_path / "run")
    args = ["nav", "--iterations", "1", "--seeds", "1", "--set", "T=2", "--quiet", "--out", out]
    assert main(args) == 0
    assert main([*args[:-2], "--set", "H=3", "--out", out]) == 2
    assert "another config (H: 4 vs 3)" in capsys.readouterr().err


@pytest.mark.benchmark
def test_identical_invocations_give_identical_results(tmp_path):
    args = ["nav", "--algo", "dop,vanilla-uct", "--iterations", "2", "--seeds", "2",
            "--set", "T=3", "--quiet"]
    a, b = tmp_path / "a", tmp_path / "b"
    assert main([*args, "--out", str(a)]) == 0
    assert main([*args, "--out", str(b)]) == 0
    assert without_timing(a / "results.jsonl") == without_timing(b / "results.jsonl")
    strip = [json.dumps(r, sort_keys=True) for r in without_timing(a / "results.jsonl")]
    assert strip == [json.dumps(r, sort_keys=True) for r in without_timing(b / "results.jsonl")]


def test_truncated_run_resumes_to_the_same_results(tmp_path):
    args = ["nav", "--iterations", "3", "--seeds", "2", "--set", "T=3", "--quiet"]
    ref, part = tmp_path / "ref", tmp_path / "part"
    assert main([*args, "--out", str(ref)]) == 0
    lines = (ref / "results.jsonl").read_text().splitlines(keepends=True)
    part.mkdir()
    (part / "results.jsonl").write_text("".join(lines[:3]))  # stopped inside iteration 2
    assert main([*args, "--out", str(part)]) == 0
    assert without_timing(part / "results.jsonl") == without_timing(ref / "results.jsonl")
    # the kept lines are the original ones, byte for byte (timing included)
    assert (part / "results.jsonl").read_text().splitlines(keepends=True)[:3] == lines[:3]
    # and a finished sweep is skipped entirely
    before = (part / "results.jsonl").read_text()
    assert main([*args, "--out", str(part)]) == 0
    assert (part / "results.jsonl").read_text() == before


@pytest.mark.benchmark
def test_interrupted_subprocess_resumes_to_the_same_results(tmp_path):
    """Ctrl-C (SIGINT) mid-sweep: exit 130, a clean message, and a resume that ends with
    exactly the results of an uninterrupted sweep."""
    args = ["nav", "--algo", "vanilla-uct", "--iterations", "8", "--seeds", "2",
            "--set", "T=25"]
    ref, part = tmp_path / "ref", tmp_path / "part"
    assert cli(*args, "--out", str(ref)).returncode == 0
    proc = subprocess.Popen([sys.executable, "-m", "refdop.run", *args, "--out", str(part)],
                            cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            text=True)
    res = part / "results.jsonl"
    deadline = time.time() + 120
    while time.time() < deadline and proc.poll() is None:
        if res.exists() and res.read_text().count("\n") >= 2:
            proc.send_signal(signal.SIGINT)
            break
        time.sleep(0.005)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    assert "interrupted" in err and "Traceback" not in err
    n_before = len(rows(res))
    assert 2 <= n_before < 16
    assert cli(*args, "--out", str(part)).returncode == 0
    assert without_timing(res) == without_timing(ref / "results.jsonl")


def test_help_lists_tasks_algos_and_every_key():
    p = cli("--help")
    assert p.returncode == 0
    for word in ("nav", "fetch", "handover", "dop", "vanilla-uct", "random-uct",
                 *cfg.field_names()):
        assert word in p.stdout, word
    assert "lambda0" in p.stdout and "0.5" in p.stdout


@pytest.mark.benchmark
@pytest.mark.parametrize("task", ["fetch", "handover"])
def test_fetch_and_handover_run_end_to_end(task, tmp_path):
    out = tmp_path / task
    args = [task, "--algo", "dop,vanilla-uct,random-uct", "--iterations", "2", "--seeds", "1",
            "--set", "T=2", "--quiet", "--out", str(out)]
    assert main(args) == 0
    r = rows(out / "results.jsonl")
    assert [(x["algo"], x["iteration"]) for x in r] == [
        ("dop", 1), ("dop", 2), ("vanilla-uct", 1), ("vanilla-uct", 2),
        ("random-uct", 1), ("random-uct", 2)]
    assert all(0.0 <= x["metrics"]["reward"] <= x["config"]["eval_horizon"] for x in r)
    assert (out / "figure.png").exists() and (out / "qnet-seed0.npz").exists()


def _finished_run(tmp_path, name="run"):
    out = tmp_path / name
    args = ["nav", "--iterations", "2", "--seeds", "2", "--set", "T=2", "--quiet", "--out",
            str(out)]
    assert main(args) == 0
    return out, args


@pytest.mark.benchmark
@pytest.mark.parametrize("damage, needle", [
    (lambda t: b"\xff\xfe not text\n", "not UTF-8"),
    (lambda t: t.replace(b'"reward":', b'"rewrd":', 1), "lacks the metric 'reward'"),
    (lambda t: t.replace(b'"iteration": 2', b'"iteration": 7', 1), "must be in [1, 2]"),
    (lambda t: t.replace(b'"version": "', b'"version": "0.0.', 1), "written by refdop 0.0."),
])
def test_damaged_results_file_is_refused_in_one_line(tmp_path, capsys, damage, needle):
    out, args = _finished_run(tmp_path)
    res = out / "results.jsonl"
    res.write_bytes(damage(res.read_bytes()))
    capsys.readouterr()
    assert main(args) == 2
    err = capsys.readouterr().err
    assert needle in err and err.count("\n") == 1 and "Traceback" not in err


@pytest.mark.benchmark
def test_torn_last_line_is_dropped_and_recomputed(tmp_path):
    ref, args = _finished_run(tmp_path, "ref")
    part = tmp_path / "part"
    part.mkdir()
    text = (ref / "results.jsonl").read_text()
    (part / "results.jsonl").write_text(text[: len(text) - 40])  # killed mid-write
    assert main([*args[:-1], str(part)]) == 0
    assert without_timing(part / "results.jsonl") == without_timing(ref / "results.jsonl")


@pytest.mark.benchmark
def test_lost_checkpoint_is_written_again_on_resume(tmp_path):
    out, args = _finished_run(tmp_path)
    (out / "qnet-seed1.npz").unlink()
    before = without_timing(out / "results.jsonl")
    assert main(args) == 0
    assert (out / "qnet-seed1.npz").exists()
    assert without_timing(out / "results.jsonl") == before


def test_two_sweeps_cannot_write_one_out_dir(tmp_path):
    fcntl = pytest.importorskip("fcntl")
    out = tmp_path / "run"
    out.mkdir()
    with open(out / ".lock", "w") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)  # as a running sweep holds it
        p = cli("nav", "--iterations", "1", "--seeds", "1", "--out", str(out))
    assert p.returncode == 2 and "another refdop run is writing" in p.stderr
    assert not (out / "results.jsonl").exists() and not (out / "manifest.json").exists()
