"""Eq. 2: the admissible set is never empty, holds the argmax, and is monotone."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from refdop.errors import RefdopError
from refdop.search import admissible_mask, admissible_set
from refdop.search.admissible import admissible_masks

qs = st.lists(st.floats(-10, 10, allow_nan=False, width=32), min_size=1, max_size=40)
lams = st.floats(0.0, 0.999)
epss = st.floats(0.0, 1.0)


@settings(max_examples=300, deadline=None)
@given(q=qs, lam=lams, eps=epss, seed=st.integers(0, 2**31))
def test_never_empty_and_contains_argmax(q, lam, eps, seed):
    q = np.array(q)
    for mode in ("offset", "probability"):
        m = admissible_set(q, lam, eps, mode, np.random.default_rng(seed))
        assert m.dtype == bool and m.shape == q.shape
        assert m.any()
        assert m[np.argmax(q)]
        assert np.all(m[q == q.max()])


@settings(max_examples=300, deadline=None)
@given(q=qs, lam=lams, eps=epss)
def test_offset_rule_is_eq_2(q, lam, eps):
    q = np.array(q)
    m = admissible_set(q, lam, eps)
    expect = (q >= lam * q.max() + eps) | (q == q.max())
    assert np.array_equal(m, expect)


@settings(max_examples=300, deadline=None)
@given(q=qs, lam1=lams, lam2=lams, eps1=epss, eps2=epss)
def test_monotone_in_lambda_and_eps(q, lam1, lam2, eps1, eps2):
    q = np.array(q)
    lo_l, hi_l = sorted((lam1, lam2))
    lo_e, hi_e = sorted((eps1, eps2))
    # a larger eps never admits more
    assert np.all(admissible_set(q, lo_l, hi_e) <= admissible_set(q, lo_l, lo_e))
    small, large = admissible_set(q, lo_l, lo_e), admissible_set(q, hi_l, lo_e)
    if q.max() >= 0:  # lambda * max grows with lambda: never more actions
        assert np.all(large <= small)
    else:             # lambda * max falls with lambda: never fewer actions
        assert np.all(small <= large)


def test_all_equal_and_all_negative():
    assert admissible_set(np.full(5, 2.0), 0.5, 0.3).all()   # all maximisers
    m = admissible_set(np.array([-3.0, -1.0, -2.0]), 0.5, 0.3)
    assert list(m) == [False, True, False]


def test_probability_mode_rate():
    """'probability': the threshold without offset, plus one random extra action with
    probability eps_A (here Q makes only the argmax admissible)."""
    q = np.array([1.0, 0.1, 0.2, 0.3])
    rng = np.random.default_rng(0)
    sizes = np.array([admissible_set(q, 0.9, 0.3, "probability", rng).sum()
                      for _ in range(20000)])
    assert set(np.unique(sizes)) == {1, 2}
    rate = np.mean(sizes == 2)
    assert abs(rate - 0.3) < 5 * np.sqrt(0.3 * 0.7 / 20000)


def test_bad_input():
    with pytest.raises(ValueError, match="finite"):
        admissible_set(np.array([1.0, np.nan]), 0.5, 0.3)
    with pytest.raises(ValueError, match="rng"):
        admissible_set(np.array([1.0]), 0.5, 0.3, "probability")


@settings(max_examples=200, deadline=None)
@given(rows=st.integers(1, 6), A=st.integers(1, 12), lam=lams, eps=epss,
       seed=st.integers(0, 2**31))
def test_batch_door_is_the_row_door(rows, A, lam, eps, seed):
    # small integers: ties and a shared maximum are common
    q = np.random.default_rng(seed).integers(-3, 4, (rows, A)).astype(np.float64)
    for mode in ("offset", "probability"):
        got = admissible_masks(q, lam, eps, mode)
        expect = np.stack([admissible_mask(row, lam, eps, mode, u_extra=1.0) for row in q])
        assert np.array_equal(got, expect)


def test_batch_door_bad_input():
    with pytest.raises(RefdopError, match="mode"):
        admissible_masks(np.zeros((2, 3)), 0.5, 0.3, "bogus")
    for bad in (np.zeros(3), np.zeros((2, 0)), np.array([[0.0, np.nan]])):
        with pytest.raises(RefdopError, match="finite"):
            admissible_masks(bad, 0.5, 0.3, "offset")
