"""The admissible action set of DOP, Eq. 2 (Sec. 3.2, step 2a): one kernel, and its doors.

`admissible_into` is the rule; the search kernel (refdop.search.kernel) calls it, and
`admissible_mask`, `admissible_masks` (rows) and `admissible_set` are its doors for Python
callers (the oracle, the diagnostics, the tests, the explainer), so that every reader
runs the very code the search runs.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from refdop.errors import RefdopError

MODES = ("offset", "probability")


@njit(cache=True)
def admissible_into(q, lam, eps_A, offset, u_extra, u_pick, mask):
    """Eq. 2, Sec. 3.2, into mask bool [A]; q float64 [A] = Q_theta(s, .).

        offset (Eq. 2 as printed):
            A~ = {a : Q(s, a) >= lambda * max_a' Q(s, a') + eps_A}  U  argmax_a Q(s, a)
        probability (Alg. 1's "probability for random admissible actions"):
            A~ = {a : Q(s, a) >= lambda * max_a' Q(s, a')}  U  argmax_a Q(s, a),
                 and if u_extra < eps_A and O, the actions outside it (in index order), is
                 not empty, also the action O[min(floor(u_pick |O|), |O| - 1)]

    Every maximiser of Q is always admitted, so A~ is never empty, even when all Q are
    negative or equal (where the inequality alone can exclude every action). u_extra
    and u_pick are uniforms in [0, 1), read only in the probability reading.
    Returns |A~|.
    """
    top = q[0]
    for a in range(1, q.shape[0]):
        top = max(top, q[a])
    threshold = lam * top + eps_A if offset else lam * top
    n_out = 0
    for a in range(q.shape[0]):
        mask[a] = q[a] >= threshold or q[a] == top
        n_out += not mask[a]
    if not offset and u_extra < eps_A and n_out > 0:
        pick = min(int(u_pick * n_out), n_out - 1)
        for a in range(q.shape[0]):
            if not mask[a]:
                if pick == 0:
                    mask[a] = True
                    n_out -= 1
                    break
                pick -= 1
    return q.shape[0] - n_out


def _check_mode(mode) -> None:
    if mode not in MODES:
        raise RefdopError(f"mode must be 'offset' or 'probability', got {mode!r}")


def _checked_q(q) -> np.ndarray:
    q = np.ascontiguousarray(q, np.float64)
    if q.ndim != 1 or q.size == 0 or not np.all(np.isfinite(q)):
        raise RefdopError(f"Q must be a finite 1-D vector, got {q!r}")
    return q


def admissible_mask(q: np.ndarray, lam: float, eps_A: float, mode: str,
                    u_extra: float = 1.0, u_pick: float = 0.0) -> np.ndarray:
    """Eq. 2 with its randomness as inputs (`admissible_into`): bool [A] for q float [A].
    u_extra = 1.0 never adds the extra action of the probability reading."""
    _check_mode(mode)
    q = _checked_q(q)
    mask = np.empty(q.shape[0], np.bool_)
    admissible_into(q, float(lam), float(eps_A), mode == "offset", float(u_extra),
                    float(u_pick), mask)
    return mask


def admissible_masks(q: np.ndarray, lam: float, eps_A: float, mode: str) -> np.ndarray:
    """The deterministic part of Eq. 2 (u_extra = 1.0: no extra action) for every row of
    q float [n, A] -> bool [n, A]: admissible_mask row by row, with q checked once."""
    _check_mode(mode)
    q = np.ascontiguousarray(q, np.float64)
    if q.ndim != 2 or q.shape[1] == 0 or not np.all(np.isfinite(q)):
        raise RefdopError(f"Q must be a finite [n, A] array with A >= 1, got shape {q.shape}")
    masks = np.empty(q.shape, np.bool_)
    lam, eps_A, offset = float(lam), float(eps_A), mode == "offset"
    for row, mask in zip(q, masks, strict=True):
        admissible_into(row, lam, eps_A, offset, 1.0, 0.0, mask)
    return masks


def admissible_set(q: np.ndarray, lam: float, eps_A: float, mode: str = "offset",
                   rng: np.random.Generator | None = None) -> np.ndarray:
    """Eq. 2 with its two uniforms drawn from `rng` (u_extra, then u_pick, on every call in
    the probability reading, so that the stream does not depend on Q); bool [A].

    Monotonicity ('offset' mode; in 'probability' mode for the thresholded part, the
    random extra action aside): the set never grows when eps_A grows. When max Q >= 0
    it never grows when lambda grows; when max Q < 0, lambda * max Q falls as lambda
    grows, so it never shrinks.
    """
    if mode != "probability":
        return admissible_mask(q, lam, eps_A, mode)
    if rng is None:
        raise RefdopError("admissible_set in 'probability' mode needs a seeded rng")
    _checked_q(q)  # bad input raises before anything is drawn
    u_extra, u_pick = rng.random(), rng.random()
    return admissible_mask(q, lam, eps_A, mode, u_extra, u_pick)
