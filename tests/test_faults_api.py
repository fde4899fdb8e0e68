"""The Python API checks its arguments at the door, and a diverging update stops with
one line that names the config key at fault, with no NumPy warning before it."""

import os
import subprocess
import sys

import numpy as np
import pytest

import sims
from refdop import config as cfg
from refdop.errors import RefdopError
from refdop.experiment.harness import Run, run_dop
from refdop.experiment.validate import check_seed

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
TINY = cfg.with_overrides(cfg.preset("nav"), ["T=1", "iterations=1", "eval_episodes=2"])


@pytest.mark.parametrize("seed", [None, True, False, [1, 2], -1, "a", 1.5, 2.0, np.float64(3),
                                  np.bool_(True), (1,), 2**63, 2**70])
def test_a_bad_seed_is_refused_naming_seed(seed):
    with pytest.raises(RefdopError, match=r"^seed must be a non-negative integer"):
        run_dop(sims.make("nav"), TINY, seed)


@pytest.mark.parametrize("seed", [0, 7, np.int64(7), np.uint8(7), 2**63 - 1,
                                  np.uint64(2**63 - 1)])
def test_an_integer_seed_is_accepted(seed):
    assert check_seed(seed) == int(seed)


def test_numpy_and_python_seeds_give_the_same_run():
    sim = sims.make("nav")
    a = run_dop(sim, TINY, 3).records[0].metrics
    b = run_dop(sim, TINY, np.int64(3)).records[0].metrics
    assert a == b


@pytest.mark.parametrize("args, needle", [
    ((None, TINY, 0), "sim must be a sims.base.Simulator"),
    (("nav", TINY, 0), "got str 'nav'"),
    ((sims.make("nav"), None, 0), "config must be a refdop.config.Config"),
    ((sims.make("nav"), cfg.to_dict(TINY), 0), "config must be a refdop.config.Config"),
])
def test_sim_and_config_are_type_checked(args, needle):
    with pytest.raises(RefdopError) as e:
        Run(*args)
    assert needle in str(e.value) and "\n" not in str(e.value)


@pytest.mark.benchmark
@pytest.mark.parametrize("setting, key", [("lr=1e308", "lr"), ("adam_eps=1e-320", "adam_eps")])
def test_divergence_is_one_line_naming_the_key_at_fault(tmp_path, setting, key):
    p = subprocess.run([sys.executable, "-m", "refdop.run", "nav", "--set", setting,
                        "--set", "T=3", "--iterations", "3", "--seeds", "1", "--quiet",
                        "--out", str(tmp_path / "run")],
                       capture_output=True, text=True, cwd=ROOT, timeout=300,
                       env={**os.environ, "PYTHONWARNINGS": "default"})
    assert p.returncode == 2, p.stderr
    assert p.stderr.count("\n") == 1 and "Warning" not in p.stderr, p.stderr
    assert p.stderr.startswith("refdop: error: ")
    other = {"lr": "adam_eps", "adam_eps": "smaller lr"}[key]
    assert key in p.stderr and other not in p.stderr, p.stderr
