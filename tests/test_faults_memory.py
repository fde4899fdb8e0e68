"""Bounded memory: a config that cannot fit is refused before it starts, in one line that
gives the estimate and the key to lower; the estimate is within a factor of 2 of the
measured peak RSS; and a sweep's memory does not grow with its finished seeds."""

import json
import math
import os
import subprocess
import sys

import pytest

import sims
from refdop import config as cfg
from refdop.errors import RefdopError
from refdop.experiment import memory
from refdop.experiment.harness import Run
from refdop.run import main

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
GB = 2**30


def _huge_t() -> int:
    """The T at which nav's dataset alone takes about 100 GB (memory.dataset_bytes)."""
    sim, c = sims.make("nav"), cfg.preset("nav")
    b = 2 * math.prod(sim.obs_shape) + 2 * math.prod(sim.state_shape) * 8 + 17
    return int(100 * GB / (c.iterations * c.H * c.descents * b))


HUGE_T = _huge_t()


def test_the_huge_config_needs_about_100_gb():
    est = memory.estimate(cfg.with_overrides(cfg.preset("nav"), [f"T={HUGE_T}"]),
                          sims.make("nav"))
    assert 90 * GB < est.total < 250 * GB
    assert max(est.parts, key=est.parts.get) == "dataset"


@pytest.fixture
def eight_gb(monkeypatch):
    monkeypatch.setattr(memory, "available_bytes", lambda: 8 * GB)


def test_the_cli_refuses_it_in_one_line_before_any_work(tmp_path, capsys, eight_gb):
    out = tmp_path / "run"
    assert main(["nav", "--set", f"T={HUGE_T}", "--quiet", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err, err
    assert "needs about" in err and "GB of memory (dataset" in err and "8 GB available" in err
    assert err.rstrip().endswith(f"lower T (now {HUGE_T})"), err
    assert not (out / "results.jsonl").exists()
    # the directory is not taken by the refused config: a smaller one may use it
    assert main(["nav", "--set", "T=2", "--iterations", "1", "--seeds", "1", "--quiet",
                 "--out", str(out)]) == 0


def test_the_api_refuses_it_too(eight_gb):
    config = cfg.with_overrides(cfg.preset("nav"), [f"T={HUGE_T}"])
    with pytest.raises(RefdopError, match=r"needs about .* GB of memory .* lower T"):
        Run(sims.make("nav"), config, 0)


@pytest.mark.parametrize("key, value", [("eval_episodes", 10**8), ("hidden", 10**6),
                                        ("conv_filters", 50_000), ("descents", 10**6)])
def test_the_key_to_lower_is_the_one_raised(key, value):
    est = memory.estimate(cfg.with_overrides(cfg.preset("nav"), [f"{key}={value}"]),
                          sims.make("nav"))
    assert memory.key_to_lower(est) == key
    with pytest.raises(RefdopError, match=rf"; lower {key} \(now {value}\)$"):
        memory.check(est, available=GB)


def test_a_fitting_config_passes():
    est = memory.estimate(cfg.preset("nav"), sims.make("nav"))
    assert memory.check(est, available=4 * GB) is est


MEASURE = r"""
import json, sys
import sims
from refdop import config as cfg
from refdop.experiment import memory
from refdop.experiment.harness import Run
task, algo, *sets = sys.argv[1:]
c = cfg.with_overrides(cfg.preset(task), sets)
sim = sims.make(task, noise=c.noise)
warm = cfg.with_overrides(cfg.preset(task), ["T=1", "iterations=1", "eval_episodes=1"])
for _ in Run(sim, warm, 0, algo).iterations():  # load every kernel first
    pass
# what this run adds: from the resident memory now, with the peak so far forgotten
# (Linux's clear_refs 5 resets VmHWM), since the warm-up's own peak may lie above it
import gc; gc.collect()
with open("/proc/self/clear_refs", "w") as fh:
    fh.write("5")
base = memory._status("VmRSS")
for _ in Run(sim, c, 0, algo).iterations():
    pass
peak = memory.peak_rss()
est = memory.estimate(c, sim, algo)
print(json.dumps(dict(base=base, peak=peak, total=est.total, variable=est.variable)))
"""


needs_proc = pytest.mark.skipif(memory.peak_rss() is None, reason="needs /proc/self/status")


# The dataset and the evaluation batch take longer to fill: benchmarks/bench_memory.py
# measures them.
@pytest.mark.benchmark
@needs_proc
@pytest.mark.parametrize("task, algo, sets", [
    ("nav", "dop", ["hidden=2048", "T=5", "iterations=2"]),  # the network, and the planner
    ("fetch", "dop", ["conv_filters=64", "T=5", "iterations=2", "eval_planner=false"]),
])
def test_the_estimate_is_within_a_factor_2_of_the_measured_peak_rss(task, algo, sets):
    p = subprocess.run([sys.executable, "-c", MEASURE, task, algo, *sets], cwd=ROOT,
                       capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    m = json.loads(p.stdout)
    assert 0.5 < m["total"] / m["peak"] < 2, m
    # and what the run adds to the interpreter, on its own
    assert 0.5 < m["variable"] / (m["peak"] - m["base"]) < 2, m


def peak_rss_of_sweep(tmp_path, seeds: int) -> int:
    code = ("import sys; from refdop.experiment import memory; from refdop.run import main; "
            "rc = main(sys.argv[1:]); print(memory.peak_rss()); sys.exit(rc)")
    p = subprocess.run([sys.executable, "-c", code, "nav", "--algo", "vanilla-uct",
                        "--iterations", "1", "--set", "T=2", "--set", "eval_episodes=2",
                        "--seeds", str(seeds), "--quiet", "--out", str(tmp_path / str(seeds))],
                       cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    return int(p.stdout.split()[-1])


@pytest.mark.benchmark
@needs_proc
def test_a_sweep_does_not_keep_its_finished_seeds(tmp_path):
    """Each nav run holds an 18 MB tree; 16 finished seeds kept would add 290 MB."""
    one, many = peak_rss_of_sweep(tmp_path, 1), peak_rss_of_sweep(tmp_path, 16)
    assert many - one < 60 * 2**20, (one, many)
