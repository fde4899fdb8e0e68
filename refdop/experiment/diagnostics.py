"""How close a learned Q_theta is to the exact Q*_gamma (refdop.exact), state by state.

    q_star = refdop.exact.solve_q_star(sim, config.gamma, config.terminal)
    states = q_star.table.states                      # or any sample of them
    d = diagnose(policy.q(states), q_star.rows(states), lam, config.eps_A, config.eps_mode)

Every metric takes Q_theta rows `q` and Q* rows `q_star` for the same n states, both
float [n, A], and returns one number:

    mean_abs_error     how far the values are
    mean_spearman      whether Q_theta orders the actions as Q* does
    admissible_recall  whether Eq. 2's pruning keeps an optimal action (what DOP needs:
                       the search can only find what the admissible set admits)
    greedy_regret      what the greedy policy pi(s) = argmax Q_theta loses per decision
    greedy_optimal     how often that greedy action is optimal

An action is optimal in s when Q*(s, a) >= max_a' Q*(s, a') - OPTIMAL_TOL.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from refdop.errors import RefdopError
from refdop.search.admissible import admissible_masks

#: Q*(s, a) within this of the row maximum counts as optimal (Q* is exact to ~1e-9 / (1 -
#: gamma) but equal actions share their bits, so ties are exact)
OPTIMAL_TOL = 1e-12


def _pair(q, q_star) -> tuple[np.ndarray, np.ndarray]:
    """Both row blocks as float64 [n, A], checked: same shape, n >= 1, finite."""
    a, b = np.asarray(q, np.float64), np.asarray(q_star, np.float64)
    if a.ndim != 2 or a.shape != b.shape or a.size == 0:
        raise RefdopError(f"Q_theta and Q* must be float arrays of one shape [n, A] with "
                          f"n, A >= 1, got shapes {a.shape} and {b.shape}")
    if not (np.isfinite(a).all() and np.isfinite(b).all()):
        raise RefdopError("Q_theta and Q* must be finite, got a NaN or inf")
    return a, b


def optimal_mask(q_star) -> np.ndarray:
    """bool [n, A]: a is optimal in s, Q*(s, a) >= max_a' Q*(s, a') - OPTIMAL_TOL."""
    q_star = np.asarray(q_star, np.float64)
    return q_star >= q_star.max(axis=1, keepdims=True) - OPTIMAL_TOL


def mean_abs_error(q, q_star) -> float:
    """MAE = (1 / (n A)) sum_{s, a} |Q_theta(s, a) - Q*(s, a)|; q, q_star float [n, A]."""
    a, b = _pair(q, q_star)
    return float(np.abs(a - b).mean())


def average_ranks(x) -> np.ndarray:
    """Ranks 1..A within each row of x float [n, A], tied values sharing their mean rank
    (e.g. [5, 3, 3] -> [3, 1.5, 1.5]): float64 [n, A]."""
    x = np.asarray(x, np.float64)
    n, A = x.shape
    order = np.argsort(x, axis=1, kind="stable")
    xs = np.take_along_axis(x, order, axis=1)
    pos = np.broadcast_to(np.arange(A), (n, A))
    starts = np.ones((n, A), bool)  # sorted position j opens a run of equal values
    starts[:, 1:] = xs[:, 1:] != xs[:, :-1]
    ends = np.ones((n, A), bool)  # sorted position j closes one
    ends[:, :-1] = starts[:, 1:]
    first = np.maximum.accumulate(np.where(starts, pos, 0), axis=1)
    last = np.minimum.accumulate(np.where(ends, pos, A - 1)[:, ::-1], axis=1)[:, ::-1]
    ranks = np.empty((n, A))
    np.put_along_axis(ranks, order, (first + last) / 2.0 + 1.0, axis=1)
    return ranks


def spearman_rows(q, q_star) -> np.ndarray:
    """Spearman's rho per state: the Pearson correlation of the two rows' average ranks,

        rho(s) = sum_a (R(s, a) - mean R) (R*(s, a) - mean R*) / sqrt(sum (.)^2 sum (.)^2),

    float64 [n] in [-1, 1]. Constant rows have no ranking, and the correlation is 0 / 0;
    the rule: both rows constant -> 1 (they agree that no action is better), exactly one
    constant -> 0 (one side has no information about the other's order).
    """
    a, b = _pair(q, q_star)
    ra, rb = average_ranks(a), average_ranks(b)
    da = ra - ra.mean(axis=1, keepdims=True)
    db = rb - rb.mean(axis=1, keepdims=True)
    va, vb = (da * da).sum(axis=1), (db * db).sum(axis=1)
    const_a, const_b = va == 0, vb == 0  # ranks are halves of integers: exact zeros
    rho = (da * db).sum(axis=1) / np.sqrt(np.where(const_a | const_b, 1.0, va * vb))
    rho = np.where(const_a | const_b, 0.0, rho)
    return np.where(const_a & const_b, 1.0, np.clip(rho, -1.0, 1.0))


def mean_spearman(q, q_star) -> float:
    """(1 / n) sum_s rho(s) of `spearman_rows`; q, q_star float [n, A]."""
    return float(spearman_rows(q, q_star).mean())


def admissible_recall(q, q_star, lam: float, eps_A: float, eps_mode: str) -> float:
    """Eq. 2, Sec. 3.2: the share of states whose admissible set holds an optimal action,

        recall = (1 / n) sum_s [ A~(s) intersects argmax_a Q*(s, a) ],
        A~(s) = {a : Q_theta(s, a) >= lam max Q_theta(s, .) (+ eps_A in 'offset' mode)}
                U argmax Q_theta(s, .),

    the deterministic part of Eq. 2 (admissible_mask with u_extra = 1.0: the random
    extra action of the 'probability' reading is never added). q, q_star float [n, A].
    """
    a, b = _pair(q, q_star)
    for name, v, hi_open in (("lambda", lam, True), ("eps_A", eps_A, False)):
        if (isinstance(v, bool) or not isinstance(v, (int, float)) or not v >= 0.0
                or (v >= 1.0 if hi_open else v > 1.0)):
            raise RefdopError(f"{name} must be a number in [0, 1{')' if hi_open else ']'}, "
                              f"got {v!r}")
    hits = (admissible_masks(a, lam, eps_A, eps_mode) & optimal_mask(b)).any(axis=1)
    return float(np.mean(hits))


def greedy_actions(q) -> np.ndarray:
    """argmax_a Q_theta(s, a), the lowest index on ties: int64 [n]."""
    return np.argmax(np.asarray(q, np.float64), axis=1).astype(np.int64)


def greedy_regret(q, q_star) -> float:
    """(1 / n) sum_s [max_a Q*(s, a) - Q*(s, argmax_a Q_theta(s, a))] >= 0: the value the
    greedy policy gives up per decision, in Q* units; q, q_star float [n, A]."""
    a, b = _pair(q, q_star)
    chosen = np.take_along_axis(b, greedy_actions(a)[:, None], axis=1)[:, 0]
    return float((b.max(axis=1) - chosen).mean())


def greedy_optimal(q, q_star) -> float:
    """(1 / n) sum_s [argmax_a Q_theta(s, a) is optimal under Q*]; q, q_star float [n, A]."""
    a, b = _pair(q, q_star)
    return float(np.take_along_axis(optimal_mask(b), greedy_actions(a)[:, None], 1).mean())


@dataclass(frozen=True)
class Diagnostics:
    """All metrics of one comparison, over n_states states (`as_dict` for results files)."""

    n_states: int
    mae: float
    spearman: float
    recall: float
    regret: float
    greedy_optimal: float

    def as_dict(self) -> dict[str, float | int]:
        return asdict(self)


def diagnose(q, q_star, lam: float, eps_A: float, eps_mode: str) -> Diagnostics:
    """Every metric of this module for Q_theta rows q and Q* rows q_star, float [n, A]."""
    a, b = _pair(q, q_star)
    return Diagnostics(len(a), mean_abs_error(a, b), mean_spearman(a, b),
                       admissible_recall(a, b, lam, eps_A, eps_mode), greedy_regret(a, b),
                       greedy_optimal(a, b))


def diagnose_config(q, q_star, config, iteration: int) -> Diagnostics:
    """`diagnose` with Eq. 2's parameters of DOP iteration i: lambda_i from the config's
    schedule, and its eps_A and eps_mode."""
    from refdop.config import lambda_schedule

    return diagnose(q, q_star, lambda_schedule(config, iteration), config.eps_A,
                    config.eps_mode)
