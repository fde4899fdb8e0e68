"""The few distributions the statistical bands need, in plain Python (no SciPy).

    t_sf(t, df)        P(T > t), Student's t:  1/2 I_{df / (df + t^2)}(df / 2, 1 / 2) for t >= 0
    t_ppf(p, df)       its inverse (bisection), for confidence intervals
    chi2_sf(x, k)      P(X > x), chi-square:    Q(k / 2, x / 2)
    welch(...)         Welch's two-sample t-test (unequal variances)
    chi2_gof(...)      Pearson's goodness of fit, small expected counts pooled
    holm(...)          Holm's step-down correction over a family of tests

The distributions (t, chi-square, Holm) come from refdop.statistics, shared with the
claims' paired tests; this module re-exports them.
"""

from __future__ import annotations

import math

import numpy as np

from refdop.statistics import betainc, chi2_sf, gammaincc, holm, t_ppf, t_sf


def mean_ci(x: np.ndarray, level: float = 0.95) -> tuple[float, float, float, float]:
    """(mean, std with ddof 1, CI low, CI high) of the mean, Student's t interval."""
    x = np.asarray(x, np.float64)
    n, m = len(x), float(x.mean())
    s = float(x.std(ddof=1)) if n > 1 else 0.0
    half = t_ppf(0.5 + level / 2, n - 1) * s / math.sqrt(n) if n > 1 else math.inf
    return m, s, m - half, m + half


def welch(a: np.ndarray, b: np.ndarray) -> tuple[float, float, float]:
    """Welch's t-test of equal means: (t, df, two-sided p).

    With zero variance on both sides the means are compared directly: p = 1 when
    they are equal, 0 when they are not.
    """
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    va, vb = a.var(ddof=1) / len(a), b.var(ddof=1) / len(b)
    diff = float(a.mean() - b.mean())
    if va + vb == 0.0:
        return (0.0 if diff == 0 else math.copysign(math.inf, diff)), math.inf, \
            1.0 if diff == 0 else 0.0
    t = diff / math.sqrt(va + vb)
    df = (va + vb) ** 2 / (va ** 2 / (len(a) - 1) + vb ** 2 / (len(b) - 1))
    return t, df, min(1.0, 2.0 * t_sf(abs(t), df))


def chi2_gof(counts: np.ndarray, probs: np.ndarray, min_expected: float = 5.0
             ) -> tuple[float, int, float]:
    """Pearson's chi-square test of counts [k] against probabilities [k] (summing to 1):
    (statistic, degrees of freedom, p). Categories expected fewer than `min_expected`
    times are pooled into one; a count in a category of probability 0 gives p = 0."""
    counts, probs = np.asarray(counts, np.float64), np.asarray(probs, np.float64)
    if np.any((probs == 0) & (counts > 0)):
        return math.inf, 0, 0.0
    expected = probs * counts.sum()
    small = expected < min_expected
    obs = list(counts[~small]) + ([counts[small].sum()] if small.any() else [])
    exp_ = list(expected[~small]) + ([expected[small].sum()] if small.any() else [])
    obs, exp_ = np.array(obs), np.array(exp_)
    keep = exp_ > 0
    obs, exp_ = obs[keep], exp_[keep]
    dof = len(obs) - 1
    if dof < 1:
        return 0.0, 0, 1.0
    stat = float(((obs - exp_) ** 2 / exp_).sum())
    return stat, dof, chi2_sf(stat, dof)


__all__ = ["betainc", "chi2_gof", "chi2_sf", "gammaincc", "holm", "mean_ci", "t_ppf", "t_sf",
           "welch"]
