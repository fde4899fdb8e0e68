"""The pieces behind the fault handling: held signals, the progress heartbeat, the
identity of a sweep, and the CLI's last line of defence for faults."""

import errno
import os
import signal
import threading
import time

import numpy as np
import pytest

import sims
from refdop import config as cfg
from refdop.agent.dataset import Dataset
from refdop.experiment import sweep
from refdop.nn import Adam, QNetwork
from refdop.nn.train import q_update
from refdop.run import main
from refdop.storage import outdir


@pytest.mark.parametrize("threads", [0, 2])
def test_signals_are_held_during_a_write_and_act_after_it(threads):
    stop = threading.Event()
    others = [threading.Thread(target=stop.wait) for _ in range(threads)]  # may get the signal
    for t in others:
        t.start()
    reached = []
    try:
        with pytest.raises(KeyboardInterrupt):
            with outdir.deferred_signals():
                os.kill(os.getpid(), signal.SIGINT)
                time.sleep(0.05)
                reached.append("after the kill")  # SIGINT waits for the block to end
    finally:
        stop.set()
    assert reached == ["after the kill"]


class FakeBar:
    def __init__(self):
        self.shown = []

    def set_postfix_str(self, text, refresh=True):
        self.shown.append(text)


def test_the_heartbeat_shows_progress_at_most_every_interval(monkeypatch):
    now = [100.0]
    monkeypatch.setattr(sweep.time, "monotonic", lambda: now[0])
    bar = FakeBar()
    tick = sweep._Ticker(bar, every=0.5)
    tick.start("dop seed 0 iteration 1")
    for _ in range(10):
        tick()
        now[0] += 0.2
    assert bar.shown == ["dop seed 0 iteration 1: 1 steps", "dop seed 0 iteration 1: 4 steps",
                         "dop seed 0 iteration 1: 7 steps", "dop seed 0 iteration 1: 10 steps"]


@pytest.mark.benchmark
def test_a_sweep_ticks_inside_every_iteration(tmp_path, monkeypatch):
    calls = []
    monkeypatch.setattr(sweep._Ticker, "__call__", lambda self: calls.append(self.label))
    args = ["nav", "--set", "T=5", "--iterations", "2", "--seeds", "1", "--quiet",
            "--out", str(tmp_path / "run")]
    assert main(args) == 0
    for i in (1, 2):
        assert calls.count(f"dop seed 0 iteration {i}") >= 5  # one per search call at least


def test_q_update_ticks_after_every_adam_step():
    rng = np.random.default_rng(0)
    ds = Dataset((1, 8, 8), (1,), np.int64)
    img = rng.integers(0, 256, (10, 1, 8, 8), dtype=np.uint8)
    z = np.zeros((10, 1), np.int64)
    ds.add_batch(z, img, np.arange(10) % 3, rng.random(10), z, img, np.zeros(10, bool))
    net = QNetwork(obs_shape=(1, 8, 8), n_actions=3, rng=rng)
    ticks = []
    stats = q_update(net, Adam(net.params, lr=1e-3), ds, gamma=0.8, batch_size=4, passes=3,
                     rng=rng, iteration=1, tick=lambda: ticks.append(1))
    assert len(ticks) == stats["steps"] == 9


def test_the_identity_holds_the_simulator_options():
    a = outdir.identity("nav", cfg.to_dict(cfg.preset("nav")), sims.make("nav"))
    b = outdir.identity("nav", cfg.to_dict(cfg.preset("nav")),
                        sims.make("nav", targets=(14, 12, 3)))
    assert a["sim"]["targets"] == [15, 12, 3]
    assert a["sim"]["obs_shape"] == list(sims.make("nav").obs_shape)
    with pytest.raises(Exception, match=r"other simulator options \(targets: \[15, 12, 3\] vs"):
        outdir.OutDir("D").refuse_other(a, b)


def test_a_manifest_alone_is_replaced(tmp_path):
    d = outdir.OutDir(str(tmp_path))
    nav = sims.make("nav")
    first = outdir.identity("nav", {"H": 4}, nav)
    second = outdir.identity("nav", {"H": 3}, nav)
    assert d.claim(first)
    assert d.claim(second)  # nothing was done under the first one
    (tmp_path / "results.jsonl").write_text("x\n")
    with pytest.raises(Exception, match=r"another config \(H: 3 vs 4\)"):
        d.claim(first)


@pytest.mark.parametrize("code, advice", [
    (errno.ENOSPC, "the disk is full"), (errno.EISDIR, "it is a directory"),
    (errno.EACCES, "not writable"), (errno.EROFS, "read-only")])
def test_io_errors_are_one_line_with_advice(code, advice):
    e = outdir.io_error("D/results.jsonl", OSError(code, os.strerror(code)), "append to")
    assert str(e).startswith(f"D/results.jsonl: cannot append to ({os.strerror(code)}); ")
    assert advice in str(e) and "\n" not in str(e)


@pytest.mark.parametrize("exc, needle", [
    (MemoryError("Unable to allocate 5.5 GiB"), "out of memory (Unable to allocate 5.5 GiB)"),
    (OSError(errno.EIO, "Input/output error", "D/x"), "D/x: Input/output error"),
])
def test_the_cli_turns_a_stray_fault_into_one_line(tmp_path, capsys, monkeypatch, exc, needle):
    def boom(self):
        raise exc

    monkeypatch.setattr(sweep.Sweep, "run", boom)
    assert main(["nav", "--quiet", "--out", str(tmp_path / "run")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and needle in err and "Traceback" not in err
