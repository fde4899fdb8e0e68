"""Paired tests over seeds: the statistics that decide each part of a claim.

Every run of one seed faces the same evaluation episodes, whatever the algorithm (the
seed's `evaluation` stream, PAPER_NOTES.md Ambiguity 15), so two algorithms' numbers
of one seed form a pair and the per-seed statistic x_s (a difference, a log ratio, a
saving) is the unit of analysis: x [n], n the seeds both ran. NumPy and the standard
library only.

    t_cdf(t, df)         Student's t, P(T <= t) = 1 - 1/2 I_{df/(df+t^2)}(df/2, 1/2), t >= 0
    t_ppf(p, df)         its inverse (bisection)
    t_test(x, mu, alt)   one-sample t-test on x: t = (mean - mu) / (s / sqrt(n)), s ddof 1
    wilcoxon(x, mu, alt) the exact signed-rank test: the distribution of W+ over all 2^n
                         sign patterns (midranks for ties, zeros dropped)
    tost(x, lo, hi)      two one-sided tests of lo < mean < hi: p = max(p_lo, p_hi)
    holm(p)              Holm's step-down adjusted p-values
    effect(x, ref)       mean, 95% CI, sample std, d_z = (mean - ref) / s

The distributions come from refdop.statistics.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from refdop.statistics import holm_adjusted, t_cdf, t_ppf

ALTERNATIVES = ("greater", "less")


def _clean(x) -> np.ndarray:
    x = np.asarray(x, np.float64).ravel()
    return x[np.isfinite(x)]


def t_test(x, mu: float = 0.0, alternative: str = "greater") -> float:
    """One-sided p of the t-test of mean(x) against mu; alternative 'greater' is
    H1: mean > mu. Equal values (s = 0) give p = 0 when their mean lies on H1's side,
    1/2 when it equals mu, 1 otherwise. Fewer than 2 values: p = 1."""
    x = _clean(x)
    if alternative not in ALTERNATIVES:
        raise ValueError(f"alternative must be one of {ALTERNATIVES}, got {alternative!r}")
    if len(x) < 2:
        return 1.0
    diff = float(x.mean()) - mu
    s = float(x.std(ddof=1))
    if s == 0.0 or not math.isfinite(diff / (s / math.sqrt(len(x)))):
        t = 0.0 if diff == 0.0 else math.copysign(math.inf, diff)
    else:
        t = diff / (s / math.sqrt(len(x)))
    up = 1.0 - t_cdf(t, len(x) - 1)  # P(T >= t)
    return up if alternative == "greater" else 1.0 - up


def _signed_rank_counts(ranks2: np.ndarray) -> np.ndarray:
    """counts[w] = the number of the 2^n sign patterns whose positive ranks sum to w,
    ranks doubled (midranks are halves) so that every sum is an integer."""
    counts = np.zeros(int(ranks2.sum()) + 1, np.float64)
    counts[0] = 1.0
    for r in ranks2.astype(np.int64):
        shifted = np.zeros_like(counts)
        shifted[r:] = counts[:len(counts) - r]
        counts = counts + shifted  # this rank's sign negative, or positive
    return counts


def wilcoxon(x, mu: float = 0.0, alternative: str = "greater") -> float:
    """One-sided exact p of the signed-rank test of x - mu, H1 'greater': values tend to
    exceed mu. Zeros are dropped (Wilcoxon), ties get midranks; the null distribution
    counts every sign pattern of the remaining ranks. No value left: p = 1."""
    d = _clean(x) - mu
    if alternative not in ALTERNATIVES:
        raise ValueError(f"alternative must be one of {ALTERNATIVES}, got {alternative!r}")
    d = d[d != 0.0]
    if len(d) == 0:
        return 1.0
    a = np.abs(d)
    order = np.argsort(a, kind="stable")
    ranks = np.empty(len(a))
    ranks[order] = np.arange(1, len(a) + 1)
    for v in np.unique(a):  # midranks for ties
        tie = a == v
        ranks[tie] = ranks[tie].mean()
    ranks2 = np.rint(2 * ranks).astype(np.int64)
    counts = _signed_rank_counts(ranks2)
    w = int(ranks2[d > 0].sum()) if alternative == "greater" else int(ranks2[d < 0].sum())
    return float(counts[w:].sum() / counts.sum())


def tost(x, lo: float, hi: float, test=t_test) -> float:
    """p of the two one-sided tests of H1: lo < mean < hi (equivalence), the larger of
    'greater than lo' and 'less than hi'."""
    return max(test(x, lo, "greater"), test(x, hi, "less"))


def outside(x, lo: float, hi: float, test=t_test) -> float:
    """p of H1: mean < lo or mean > hi, the two one-sided tests Bonferroni-combined."""
    return min(1.0, 2.0 * min(test(x, lo, "less"), test(x, hi, "greater")))


holm = holm_adjusted  # the claims read adjusted p-values


@dataclass(frozen=True)
class Effect:
    """The size of a per-seed statistic: mean with its 95% t interval, the sample std
    (ddof 1), and d_z, the mean's standardised distance from the claimed value."""

    n: int
    mean: float
    low: float
    high: float
    sd: float
    d_z: float


def effect(x, ref: float = 0.0, level: float = 0.95) -> Effect:
    x = _clean(x)
    n = len(x)
    if n == 0:
        return Effect(0, math.nan, math.nan, math.nan, math.nan, math.nan)
    m = float(x.mean())
    if n == 1:
        return Effect(1, m, -math.inf, math.inf, math.nan, math.nan)
    s = float(x.std(ddof=1))
    half = t_ppf(0.5 + level / 2, n - 1) * s / math.sqrt(n)
    dz = (m - ref) / s if s > 0 else (0.0 if m == ref else math.copysign(math.inf, m - ref))
    return Effect(n, m, m - half, m + half, s, dz)
