"""Statistical bands: whole runs through the harness, and the simulators' chance parts."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

import sims
from refdop.oracle import __main__ as cli
from refdop.oracle import bands as B
from refdop.oracle import stats

TINY = ["iterations=2", "T=2", "eval_episodes=2", "eval_horizon=3", "H=2", "M=1",
        "rollout_cap=3"]


@pytest.fixture(scope="module")
def band_dirs(tmp_path_factory):
    root = tmp_path_factory.mktemp("bands")
    for name, first in (("ref", 0), ("other", 50)):
        assert cli.main(["bands", "--task", "nav", "--algo", "dop", "--seeds", "5",
                         "--samples", "4000", "--first-seed", str(first), "--out",
                         str(root / name), *sum((["--set", s] for s in TINY), [])]) == 0
    return root


@pytest.mark.benchmark
def test_bands_record_mean_std_and_ci_per_iteration(band_dirs):
    doc = json.loads((band_dirs / "ref" / B.BANDS).read_text())
    assert doc["seeds"] == [0, 1, 2, 3, 4] and doc["config"]["iterations"] == 2
    for m in B.METRICS:
        s = doc["metrics"][m]
        x = np.array(s["per_seed"])
        assert x.shape == (5, 2)
        assert np.allclose(s["mean"], x.mean(0)) and np.allclose(s["std"], x.std(0, ddof=1))
        assert all(lo <= mu <= hi for lo, mu, hi in zip(s["ci95_low"], s["mean"],
                                                         s["ci95_high"], strict=True))
    assert "--seeds 5" in doc["command"] and "--set T=2" in doc["command"]


def test_other_seeds_of_refdop_pass_and_a_shifted_reward_fails(band_dirs, tmp_path, capsys):
    ref, other = str(band_dirs / "ref"), band_dirs / "other"
    assert cli.main(["check", "--bands", ref, "--results", str(other)]) == 0
    assert "FAIL" not in capsys.readouterr().out
    doc = json.loads((other / B.BANDS).read_text())
    results = {"schema": doc["schema"], "schema_version": 1, "kind": "bands-results",
               "task": "nav", "algo": "dop",
               "metrics": {m: (np.array(doc["metrics"][m]["per_seed"])
                               + (5.0 if m == "reward" else 0.0)).tolist() for m in B.METRICS}}
    (tmp_path / B.BANDS).write_text(json.dumps(results))
    assert cli.main(["check", "--bands", ref, "--results", str(tmp_path)]) == 1
    out = capsys.readouterr().out
    assert {ln.split()[0] for ln in out.splitlines() if " FAIL " in ln} == {
        "reward[1]", "reward[2]"}
    assert "skipped: no reset samples" in out


def test_bad_bands_files_exit_2(band_dirs, tmp_path, capsys):
    (tmp_path / B.BANDS).write_text('{"schema": "refdop-oracle", "schema_version": 2}')
    assert cli.main(["check", "--bands", str(band_dirs / "ref"), "--results",
                     str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "schema_version must be 1, got 2" in err[0]


@pytest.mark.parametrize("task", ["nav", "fetch", "handover"])
def test_the_reset_law_holds_for_refdop_and_fails_when_biased(task):
    sim = sims.make(task)
    rng = np.random.default_rng(3)
    resets = np.array([sim.reset(rng) for _ in range(3000)])
    rows = B._check_reset(sim, resets)
    assert all(ok for _, ok, _ in rows), rows
    keys, marg = B.reset_support(sim)
    total = [p.sum() for _, p in marg]
    assert np.allclose(total, 1.0)
    biased = resets.copy()
    j = next(j for j, (v, _) in enumerate(marg) if len(v) > 2)
    low = biased[:, j] == marg[j][0][0]
    biased[low, j] = marg[j][0][1]  # the smallest value never drawn
    failed = {n for n, ok, _ in B._check_reset(sim, biased) if not ok}
    assert f"reset coordinate {j}" in failed


def test_reset_support_catches_impossible_states():
    sim = sims.make("nav")
    resets = np.array([sim.reset(np.random.default_rng(k)) for k in range(500)])
    resets[0, 1] = resets[0, 0]  # two robots on one square
    rows = dict((n, ok) for n, ok, _ in B._check_reset(sim, resets))
    assert rows["reset support"] is False


@pytest.mark.parametrize("task", ["nav", "fetch", "handover"])
def test_the_noise_law_holds_and_a_wrong_rate_fails(task):
    sim = sims.make(task)
    state, action = B._noise_pair(sim)
    intended, keys, probs = B.noise_outcomes(sim, state, action)
    assert math.isclose(probs.sum(), 1.0) and intended in keys.tolist()
    ref = {"keys": keys.tolist(), "probs": probs.tolist(), "intended_key": intended,
           "noise": sim.noise}
    n = 3000 if task != "handover" else 1500
    for noise, ok in ((0.05, True), (0.25, False)):
        s = sims.make(task, noise=noise)
        nxt, _, _ = s.step_batch(np.repeat(state[None], n, 0), np.full(n, action),
                                 np.random.default_rng(4))
        name, passed, detail = B._check_noise(sim, ref, nxt)
        assert passed == ok, detail


def test_chi2_gof_and_holm():
    assert stats.chi2_gof([50, 50], [0.5, 0.5])[2] == 1.0
    assert stats.chi2_gof([100, 0], [0.5, 0.5])[2] < 1e-20
    assert stats.chi2_gof([10, 1], [1.0, 0.0])[2] == 0.0  # an impossible outcome
    assert stats.holm([0.001, 0.04, 0.5], 0.05) == [True, False, False]
    assert stats.holm([0.01, 0.02, 0.03], 0.1) == [True, True, True]


def test_stats_match_scipy():
    sp = pytest.importorskip("scipy.stats")
    for df in (1.0, 2.5, 19.0, 150.0):
        for t in (-3.0, -0.2, 0.0, 1.7, 6.0):
            assert math.isclose(stats.t_sf(t, df), sp.t.sf(t, df), rel_tol=1e-9, abs_tol=1e-14)
        assert math.isclose(stats.t_ppf(0.975, df), sp.t.ppf(0.975, df), rel_tol=1e-9)
    for k in (1, 4, 30, 300):
        for x in (0.1, k * 0.8, k * 1.5, k + 40.0):
            assert math.isclose(stats.chi2_sf(x, k), sp.chi2.sf(x, k), rel_tol=1e-9,
                                abs_tol=1e-15)
    a, b = np.random.default_rng(0).normal(0, 1, 12), np.random.default_rng(1).normal(1, 2, 9)
    t, df, p = stats.welch(a, b)
    ref = sp.ttest_ind(a, b, equal_var=False)
    assert math.isclose(t, ref.statistic) and math.isclose(p, ref.pvalue, rel_tol=1e-9)
