"""The distributions refdop's statistics need, in plain Python (no SciPy): one home for
the claims' paired tests (refdop.reproduce.paired) and the oracle's bands
(refdop.oracle.stats).

    t_cdf(t, df), t_sf    Student's t: P(T <= t) = 1 - 1/2 I_{df/(df+t^2)}(df/2, 1/2), t >= 0
    t_ppf(p, df)          its inverse (bisection)
    chi2_sf(x, k)         P(X > x), chi-square: Q(k / 2, x / 2)
    holm_adjusted(p)      Holm's step-down adjusted p-values
    holm(p, alpha)        which tests Holm rejects at family level alpha

I_x(a, b) is the regularised incomplete beta function and Q(a, x) the regularised
upper incomplete gamma function, both by Numerical Recipes' continued fractions
(Press et al., 3rd ed., Sec. 6.2 and 6.4; modified Lentz), accurate to about 1e-12.
"""

from __future__ import annotations

import math

import numpy as np

_EPS, _TINY, _ITERS = 1e-15, 1e-300, 500


def _betacf(a: float, b: float, x: float) -> float:
    """The continued fraction of I_x(a, b), converging for x < (a + 1) / (a + b + 2)."""
    qab, qap, qam = a + b, a + 1.0, a - 1.0
    c, d = 1.0, 1.0 - qab * x / qap
    d = 1.0 / (d if abs(d) > _TINY else _TINY)
    h = d
    for m in range(1, _ITERS):
        m2 = 2 * m
        for aa in (m * (b - m) * x / ((qam + m2) * (a + m2)),
                   -(a + m) * (qab + m) * x / ((a + m2) * (qap + m2))):
            d = 1.0 + aa * d
            d = 1.0 / (d if abs(d) > _TINY else _TINY)
            c = 1.0 + aa / c
            c = c if abs(c) > _TINY else _TINY
            h *= d * c
        if abs(d * c - 1.0) < _EPS:
            break
    return h


def betainc(a: float, b: float, x: float) -> float:
    """I_x(a, b) for a, b > 0 and x in [0, 1]."""
    if x <= 0.0:
        return 0.0
    if x >= 1.0:
        return 1.0
    front = math.exp(math.lgamma(a + b) - math.lgamma(a) - math.lgamma(b)
                     + a * math.log(x) + b * math.log1p(-x))
    if x < (a + 1.0) / (a + b + 2.0):
        return front * _betacf(a, b, x) / a
    return 1.0 - front * _betacf(b, a, 1.0 - x) / b


def t_cdf(t: float, df: float) -> float:
    """P(T <= t) for Student's t with df > 0 degrees of freedom (t may be +-inf)."""
    if math.isinf(t):
        return 1.0 if t > 0 else 0.0
    t2 = t * t
    if t2 >= df:  # I_x(a, b) = 1 - I_{1-x}(b, a): pass the smaller of x, 1 - x exactly
        tail = 0.5 * betainc(0.5 * df, 0.5, df / (df + t2))
    else:
        tail = 0.5 * (1.0 - betainc(0.5, 0.5 * df, t2 / (df + t2)))
    return 1.0 - tail if t >= 0 else tail


def t_ppf(p: float, df: float) -> float:
    """The t with t_cdf(t, df) = p, 0 < p < 1, by bisection to 1e-12."""
    lo, hi = -1e7, 1e7
    for _ in range(300):
        mid = 0.5 * (lo + hi)
        if t_cdf(mid, df) < p:
            lo = mid
        else:
            hi = mid
        if hi - lo < 1e-12 * max(1.0, abs(mid)):
            break
    return 0.5 * (lo + hi)


def t_sf(t: float, df: float) -> float:
    """P(T > t) for Student's t with df degrees of freedom."""
    return 1.0 - t_cdf(t, df)


def gammaincc(a: float, x: float) -> float:
    """Q(a, x), the regularised upper incomplete gamma function."""
    if x <= 0.0:
        return 1.0
    log_front = -x + a * math.log(x) - math.lgamma(a)
    if x < a + 1.0:  # the series of P(a, x)
        term = total = 1.0 / a
        for n in range(1, _ITERS):
            term *= x / (a + n)
            total += term
            if abs(term) < abs(total) * _EPS:
                break
        return 1.0 - total * math.exp(log_front)
    b = x + 1.0 - a  # the continued fraction of Q(a, x)
    c, d = 1.0 / _TINY, 1.0 / b
    h = d
    for i in range(1, _ITERS):
        an = -i * (i - a)
        b += 2.0
        d = an * d + b
        d = 1.0 / (d if abs(d) > _TINY else _TINY)
        c = b + an / c
        c = c if abs(c) > _TINY else _TINY
        h *= d * c
        if abs(d * c - 1.0) < _EPS:
            break
    return math.exp(log_front) * h


def chi2_sf(x: float, k: float) -> float:
    """P(X > x) for a chi-square with k degrees of freedom."""
    return gammaincc(0.5 * k, 0.5 * x)


def holm_adjusted(pvalues) -> np.ndarray:
    """Holm's step-down adjusted p-values [m]: p_(j) sorted ascending is adjusted to
    max_{k <= j} min(1, (m - k + 1) p_(k)); reject where the adjusted p <= alpha."""
    p = np.asarray(pvalues, np.float64)
    m = len(p)
    order = np.argsort(p, kind="stable")
    adjusted = np.empty(m)
    running = 0.0
    for k, i in enumerate(order):
        running = max(running, min(1.0, (m - k) * p[i]))
        adjusted[i] = running
    return adjusted


def holm(pvalues, alpha: float) -> list[bool]:
    """Holm's step-down procedure: True where the test is rejected at family level alpha."""
    return [bool(p <= alpha) for p in holm_adjusted(pvalues)]
