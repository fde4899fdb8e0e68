"""Checkpoints bound to their run; signals and the worker processes; the scheduler's
address. A swapped or foreign checkpoint is recomputed from its seed, with one line
saying so; SIGTERM and SIGINT end `reproduce` with one line (143, 130), its workers
stopped, no semaphore left, and the same command resumes; workers die with their
client; `refdop.run` answers SIGTERM before its slow imports."""

import os
import shutil
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from faulthelp import (
    REPRO,
    ROOT,
    RUN,
    alive,
    by_key,
    cli,
    copy,
    descendants,
    finished_repro,
    finished_run,
    one_line,
    without_timing,
)

from refdop.nn.checkpoint import load_checkpoint
from refdop.reproduce.cli import main as reproduce
from refdop.run import main as run


def _swap(a, b):
    for suffix in ("", ".sha256"):
        tmp = str(a) + ".swap"
        os.replace(str(a) + suffix, tmp)
        os.replace(str(b) + suffix, str(a) + suffix)
        os.replace(tmp, str(b) + suffix)


# --- checkpoints bound to their run -----------------------------------------------------------
@pytest.mark.benchmark
def test_run_swapped_checkpoints_are_recomputed_from_their_seeds(tmp_path, capsys):
    out = copy(finished_run(), tmp_path / "run")
    good = {s: load_checkpoint(os.path.join(out, f"qnet-seed{s}.npz"))[0] for s in (0, 1)}
    _swap(os.path.join(out, "qnet-seed0.npz"), os.path.join(out, "qnet-seed1.npz"))
    before = without_timing(os.path.join(out, "results.jsonl"))
    assert run([*RUN, "--out", out]) == 0
    err = capsys.readouterr().err
    for s, other in ((0, 1), (1, 0)):
        assert f"qnet-seed{s}.npz: it belongs to another run (seed {other}, this run's is " \
               f"{s}); recomputing it from seed {s}" in err, err
        net, _, extra = load_checkpoint(os.path.join(out, f"qnet-seed{s}.npz"))
        assert extra["seed"] == s
        for k, v in good[s].params.items():
            np.testing.assert_array_equal(net.params[k], v)
    assert without_timing(os.path.join(out, "results.jsonl")) == before


@pytest.mark.benchmark
def test_run_a_checkpoint_from_another_sweep_is_recomputed(tmp_path, capsys):
    out = copy(finished_run(), tmp_path / "run")
    other = tmp_path / "t5"
    assert run([*RUN, "--set", "T=5", "--seeds", "1", "--out", str(other)]) == 0
    for suffix in ("", ".sha256"):
        shutil.copy(other / f"qnet-seed0.npz{suffix}", os.path.join(out, f"qnet-seed0.npz{suffix}"))
    capsys.readouterr()
    assert run([*RUN, "--out", out]) == 0
    err = capsys.readouterr().err
    assert "qnet-seed0.npz: it belongs to another run (config_digest" in err, err
    assert "recomputing it from seed 0" in err
    _, config, _ = load_checkpoint(os.path.join(out, "qnet-seed0.npz"))
    assert config["T"] == 2


@pytest.mark.benchmark
def test_reproduce_swapped_and_foreign_checkpoints_are_recomputed(tmp_path, capsys):
    out = copy(finished_repro(), tmp_path / "repro")
    ck = os.path.join(out, "checkpoints")
    assert reproduce([*REPRO, "--seeds", "2", "--algos", "dop", "--workers", "1",
                      "--out", out]) == 0
    _swap(os.path.join(ck, "nav-dop-seed0.npz"), os.path.join(ck, "nav-dop-seed1.npz"))
    capsys.readouterr()
    assert reproduce([*REPRO, "--seeds", "2", "--algos", "dop", "--workers", "1",
                      "--out", out]) == 0
    err = capsys.readouterr().err
    assert "nav-dop-seed0.npz: it belongs to another run (seed 1" in err, err
    assert "nav-dop-seed1.npz: it belongs to another run (seed 0" in err, err
    for s in (0, 1):
        assert load_checkpoint(os.path.join(ck, f"nav-dop-seed{s}.npz"))[2]["seed"] == s
    assert len(by_key(os.path.join(out, "results.jsonl"))) == 3  # nothing duplicated


# --- signals ----------------------------------------------------------------------------------
SLOW = ["--tasks", "nav", "--algos", "vanilla-uct", "--seeds", "4", "--iterations", "6",
        "--set", "T=25", "--workers", "2"]


def _lines(path) -> int:
    return open(path, "rb").read().count(b"\n") if os.path.exists(path) else 0


def _start_reproduce(out, *extra):
    return subprocess.Popen([sys.executable, "-m", "refdop.reproduce", *SLOW, *extra,
                             "--out", str(out)], cwd=ROOT, stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True, start_new_session=True)


def _wait_for_workers(proc, n=2, timeout=120):
    deadline = time.time() + timeout
    while time.time() < deadline and proc.poll() is None:
        kids = descendants(proc.pid)
        if len(kids) >= n + 2:  # the fork server, its workers, the resource tracker
            time.sleep(1.0)     # and let them start their first units
            return descendants(proc.pid)
        time.sleep(0.05)
    pytest.fail("the workers did not start")


@pytest.mark.benchmark
@pytest.mark.parametrize("sig, code", [(signal.SIGTERM, 143), (signal.SIGINT, 130)])
def test_a_signal_to_the_group_stops_reproduce_with_one_line_and_it_resumes(
        tmp_path, sig, code):
    out = tmp_path / "repro"
    proc = _start_reproduce(out, "--quiet")
    kids = _wait_for_workers(proc)
    os.killpg(proc.pid, sig)  # as a terminal's Ctrl-C, or a job scheduler, does
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == code, err
    one_line(err, f"refdop: interrupted ({signal.Signals(sig).name})", "the same command resumes")
    assert "leaked" not in err and "semaphore" not in err, err
    deadline = time.time() + 10
    while time.time() < deadline and any(alive(p) for p in kids):
        time.sleep(0.1)
    assert not [p for p in kids if alive(p)], "a worker outlived its client"
    p = cli("refdop.reproduce", *SLOW, "--quiet", "--out", str(out), timeout=600)
    assert p.returncode == 0, p.stderr
    assert len(by_key(out / "results.jsonl")) == 4 * 6


@pytest.mark.benchmark
def test_workers_die_with_a_killed_client(tmp_path):
    out = tmp_path / "repro"
    proc = _start_reproduce(out, "--quiet")
    kids = _wait_for_workers(proc)
    os.kill(proc.pid, signal.SIGKILL)  # the client only
    proc.communicate(timeout=60)
    deadline = time.time() + 15
    while time.time() < deadline and any(alive(p) for p in kids):
        time.sleep(0.1)
    left = [p for p in kids if alive(p)]
    for p in left:
        os.kill(p, signal.SIGKILL)
    assert not left, "worker processes outlived their killed client"


PROBE = r"""
import runpy, signal, sys
class Probe:
    def find_spec(self, name, path=None, target=None):
        if name == "numpy":
            sys.meta_path.remove(self)
            print("handler when numpy loads:", signal.getsignal(signal.SIGTERM) not in
                  (signal.SIG_DFL, None), flush=True)
        return None
sys.meta_path.insert(0, Probe())
sys.argv = ["refdop.run", "--help"]
runpy.run_module("refdop.run", run_name="__main__")
"""


def test_run_has_its_sigterm_handler_before_numpy_loads():
    p = subprocess.run([sys.executable, "-c", PROBE], capture_output=True, text=True,
                       cwd=ROOT, timeout=120)
    assert "handler when numpy loads: True" in p.stdout, p.stdout + p.stderr


def _sigterm_caught(pid: int) -> bool:
    with open(f"/proc/{pid}/status", encoding="ascii") as fh:
        caught = next(int(ln.split()[1], 16) for ln in fh if ln.startswith("SigCgt:"))
    return bool(caught >> (signal.SIGTERM - 1) & 1)


@pytest.mark.skipif(not os.path.isdir("/proc/self"), reason="needs /proc")
def test_run_sigterm_at_its_start_is_one_line(tmp_path):
    proc = subprocess.Popen([sys.executable, "-m", "refdop.run", *RUN, "--out",
                             str(tmp_path / "run")], cwd=ROOT, stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True)
    while proc.poll() is None and not _sigterm_caught(proc.pid):
        time.sleep(0.0005)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 143, err
    one_line(err, "refdop: interrupted (SIGTERM)")


# --- the scheduler's address ------------------------------------------------------------------
@pytest.mark.benchmark
@pytest.mark.parametrize("address, needle", [
    ("", "--scheduler must be the address of a Dask scheduler"),
    ("foo://bar", "unknown scheme 'foo'"),
    ("tcp://", "needs a host and a port"),
    ("inproc://nothing", "an inproc address names a scheduler inside one process"),
    ("tcp://127.0.0.1:1", "cannot reach the Dask scheduler at 'tcp://127.0.0.1:1'"),
])
def test_a_bad_scheduler_is_the_line_alone(tmp_path, address, needle):
    pytest.importorskip("distributed")
    p = cli("refdop.reproduce", "--tasks", "nav", "--seeds", "1", "--scheduler", address,
            "--out", str(tmp_path / "x"), timeout=120)
    assert p.returncode == 2
    one_line(p.stderr, needle)  # and no Client.__del__ traceback after it
