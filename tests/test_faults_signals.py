"""Signals: SIGTERM stops like Ctrl-C (one line, stderr's first, exit 143; SIGINT 130), and
a sweep killed at random times (SIGKILL) resumes to exactly the uninterrupted results."""

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from refdop.nn.checkpoint import load_checkpoint

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SMALL = ["nav", "--set", "T=2", "--set", "eval_episodes=4", "--iterations", "3", "--seeds", "2"]


def start(args, **kw):
    return subprocess.Popen([sys.executable, "-m", "refdop.run", *args], cwd=ROOT,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, **kw)


def without_timing(path):
    with open(path, encoding="utf-8") as fh:
        return [{k: v for k, v in json.loads(ln).items() if k != "timing"} for ln in fh
                if ln.strip()]


def lines(path):
    return path.read_text().count("\n") if path.exists() else 0


@pytest.mark.parametrize("sig, code", [(signal.SIGTERM, 143), pytest.param(
    signal.SIGINT, 130, marks=pytest.mark.benchmark)])
def test_a_signal_stops_with_one_line_first_on_stderr(tmp_path, sig, code):
    out = tmp_path / "run"
    proc = start(["nav", "--algo", "vanilla-uct", "--iterations", "8", "--seeds", "2",
                  "--set", "T=25", "--out", str(out)])
    deadline = time.time() + 120
    while time.time() < deadline and proc.poll() is None and lines(out / "results.jsonl") < 2:
        time.sleep(0.01)
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == code, err
    first = err.split("\n")[0]
    assert first.startswith("refdop: interrupted") and signal.Signals(sig).name in first, err
    assert "the same command resumes" in first
    assert "Traceback" not in err and err.count("\n") == 1, err


@pytest.mark.benchmark
def test_five_random_kills_then_a_resume_give_the_uninterrupted_results(tmp_path):
    ref, part = tmp_path / "ref", tmp_path / "part"
    assert subprocess.run([sys.executable, "-m", "refdop.run", *SMALL, "--quiet", "--out",
                           str(ref)], cwd=ROOT, capture_output=True).returncode == 0
    rng = np.random.default_rng(2024)
    res = part / "results.jsonl"
    for _ in range(5):
        # a random point of the run: after 1 or 2 more lines (of 6) than there were, plus a
        # random fraction of the time one line takes, so that some kills land mid-write
        want = min(lines(res) + int(rng.integers(1, 3)), 6)
        delay = float(rng.uniform(0.0, 0.06))
        proc = start([*SMALL, "--quiet", "--out", str(part)])
        deadline = time.time() + 60
        while proc.poll() is None and time.time() < deadline and lines(res) < want:
            time.sleep(0.002)
        time.sleep(delay)
        proc.kill()
        proc.communicate(timeout=60)
    p = subprocess.run([sys.executable, "-m", "refdop.run", *SMALL, "--quiet", "--out",
                        str(part)], cwd=ROOT, capture_output=True, text=True)
    assert p.returncode == 0, p.stderr
    assert without_timing(part / "results.jsonl") == without_timing(ref / "results.jsonl")
    for seed in (0, 1):
        a, _, _ = load_checkpoint(ref / f"qnet-seed{seed}.npz")
        b, _, _ = load_checkpoint(part / f"qnet-seed{seed}.npz")
        for k, v in a.params.items():
            np.testing.assert_array_equal(b.params[k], v)
    assert not [q.name for q in part.iterdir() if ".tmp" in q.name]
