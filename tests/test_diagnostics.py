"""refdop.experiment.diagnostics: Q_theta against the exact Q*, each metric computed by hand
on a 2-state, 2-action MDP, then properties on random rows and on nav's Q*."""

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from test_exact import TwoStates

import sims
from refdop import config as cfg
from refdop import exact
from refdop.errors import RefdopError
from refdop.experiment import diagnostics as D

#: Q_theta on the two states of TwoStates (Q* = [[11/7, 13/7], [13/7, 11/7]])
Q_THETA = np.array([[1.0, 0.5], [2.0, 2.0]])


@pytest.fixture(scope="module")
def q_star():
    qs = exact.solve_q_star(TwoStates(), 0.5, "absorbing")
    rows = qs.rows(np.array([[0], [1]]))
    np.testing.assert_allclose(rows, TwoStates.Q_STAR, rtol=0, atol=1e-9)
    return rows


def test_metrics_by_hand(q_star):
    # |1 - 11/7| + |0.5 - 13/7| + |2 - 13/7| + |2 - 11/7| = (8 + 19 + 2 + 6) / 14 = 2.5
    assert D.mean_abs_error(Q_THETA, q_star) == pytest.approx(2.5 / 4, abs=1e-9)
    # s0: ranks (2, 1) against (1, 2): -1; s1: Q_theta constant, Q* not: 0 by the rule
    assert D.spearman_rows(Q_THETA, q_star).tolist() == [-1.0, 0.0]
    assert D.mean_spearman(Q_THETA, q_star) == -0.5
    # offset, lambda 0.5, eps_A 0.3: s0 admits a0 only (0.5 < 0.5 * 1 + 0.3), but a1 is
    # optimal: miss; s1: threshold 1.3 admits both: hit
    assert D.admissible_recall(Q_THETA, q_star, 0.5, 0.3, "offset") == 0.5
    # probability (no offset; the extra random action never added): s0 admits a1 too
    assert D.admissible_recall(Q_THETA, q_star, 0.5, 0.3, "probability") == 1.0
    assert D.admissible_recall(Q_THETA, q_star, 0.6, 1.0, "probability") == 0.5
    # greedy: s0 -> a0, loses 13/7 - 11/7 = 2/7; s1 ties -> a0, optimal
    assert D.greedy_regret(Q_THETA, q_star) == pytest.approx(1 / 7, abs=1e-9)
    assert D.greedy_optimal(Q_THETA, q_star) == 0.5
    d = D.diagnose(Q_THETA, q_star, 0.5, 0.3, "offset")
    assert d.as_dict() == dict(n_states=2, mae=D.mean_abs_error(Q_THETA, q_star),
                               spearman=-0.5, recall=0.5, regret=d.regret, greedy_optimal=0.5)


def test_constant_rows_rule_and_ties():
    assert D.spearman_rows([[1.0, 1.0]], [[3.0, 3.0]]).tolist() == [1.0]
    assert D.spearman_rows([[1.0, 2.0]], [[3.0, 3.0]]).tolist() == [0.0]
    assert D.average_ranks([[5.0, 3.0, 3.0, 1.0]]).tolist() == [[4.0, 2.5, 2.5, 1.0]]
    # ranks (1.5, 1.5, 3) and (1, 2, 3): 1.5 / sqrt(1.5 * 2) = sqrt(3) / 2
    assert D.mean_spearman([[1.0, 1.0, 2.0]], [[1.0, 2.0, 3.0]]) == pytest.approx(
        np.sqrt(3) / 2, abs=1e-12)


def naive_ranks(row):
    vals = sorted(row)
    return [np.mean([i + 1 for i, v in enumerate(vals) if v == x]) for x in row]


def naive_spearman(a, b):
    ra, rb = np.array(naive_ranks(a)), np.array(naive_ranks(b))
    if np.ptp(ra) == 0 or np.ptp(rb) == 0:
        return 1.0 if np.ptp(ra) == np.ptp(rb) == 0 else 0.0
    return float(np.corrcoef(ra, rb)[0, 1])


rows = st.integers(1, 6).flatmap(lambda A: st.tuples(
    arrays(np.float64, (4, A), elements=st.integers(-3, 3).map(float)),
    arrays(np.float64, (4, A), elements=st.integers(-3, 3).map(float))))


@given(rows)
def test_spearman_equals_a_naive_twin(pair):
    a, b = pair
    got = D.spearman_rows(a, b)
    want = [naive_spearman(x, y) for x, y in zip(a, b, strict=True)]
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)
    assert D.average_ranks(a).tolist() == [naive_ranks(x) for x in a]


@given(arrays(np.float64, (5, 7), elements=st.integers(-20, 20).map(lambda x: x / 2)))
def test_spearman_ignores_increasing_transforms(a):
    b = np.exp(a / 4) * 3 - 1  # strictly increasing, ties preserved
    np.testing.assert_allclose(D.spearman_rows(a, a), D.spearman_rows(a, b), atol=1e-12)
    assert np.all(D.spearman_rows(a, -a)[np.ptp(a, axis=1) > 0] <= -1 + 1e-12)


def test_q_star_against_itself_and_a_perturbation():
    qs = exact.solve_q_star(sims.make("nav"))
    q = qs.q[::7]
    d = D.diagnose_config(q, q, cfg.preset("nav"), 3)
    assert (d.mae, d.recall, d.regret, d.greedy_optimal) == (0.0, 1.0, 0.0, 1.0)
    assert d.spearman == 1.0 and d.n_states == len(q)
    noisy = q + np.random.default_rng(0).normal(0, 0.05, q.shape)
    e = D.diagnose(noisy, q, 0.6, 0.3, "probability")
    assert 0 < e.mae < 0.05 and e.regret > 0 and e.greedy_optimal < 1 and e.spearman < 1
    assert e.recall >= e.greedy_optimal  # the admissible set holds the greedy action


def test_bad_input_is_one_clear_line(q_star):
    for args, match in (((Q_THETA[:1], q_star), "one shape"),
                        ((np.ones(2), np.ones(2)), "one shape"),
                        ((np.full((2, 2), np.nan), q_star), "finite")):
        with pytest.raises(RefdopError, match=match):
            D.mean_abs_error(*args)
    with pytest.raises(RefdopError, match=r"lambda must be a number in \[0, 1\), got 1.0"):
        D.admissible_recall(Q_THETA, q_star, 1.0, 0.3, "offset")
    with pytest.raises(RefdopError, match=r"eps_A must be a number in \[0, 1\]"):
        D.admissible_recall(Q_THETA, q_star, 0.5, -0.1, "offset")
    with pytest.raises(RefdopError, match="mode must be 'offset' or 'probability'"):
        D.diagnose(Q_THETA, q_star, 0.5, 0.3, "both")
