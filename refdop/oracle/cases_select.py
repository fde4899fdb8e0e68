"""Oracle cases, stages `eq2` and `eq3`: the admissible set and the optimistic selection.

    eq2.<mode>.*   rows q [K, A], lambda [K], eps_A [K] and the two uniforms of the
                   'probability' reading -> the admissible mask [K, A] (Eq. 2)
    eq3.<value>.*  rows of values [K, A], counts eta [K, A], candidate masks [K, A],
                   C [K] and the tie-break uniform u [K] -> the scores [K, A] and the
                   selected action [K] (Eq. 3); value 'q' is DOP's Q_theta term, 'mean'
                   the UCT baselines' mean backed-up return (values are then sums)

The roll-out policy's epsilon-greedy choice is pinned inside whole searches
(search.rollout_eps, search.rollout_random: refdop.oracle.cases_search).
"""

from __future__ import annotations

import numpy as np

from refdop.oracle.suite import Case, close, exact
from refdop.search import tree as T
from refdop.search.admissible import admissible_mask

#: Eq. 3's scores are one log, one sqrt, a division and an add in float64; infinities
#: (unvisited candidates, non-candidates) must match exactly.
SCORE_TOL = close(1e-12, 1e-12)


def compute_eq2(inputs: dict, p: dict) -> dict:
    """kind eq2: one admissible mask per row."""
    rows = [admissible_mask(q, lam, e, p["mode"], ue, up) for q, lam, e, ue, up in zip(
        inputs["q"], inputs["lam"], inputs["eps_A"], inputs["u_extra"], inputs["u_pick"],
        strict=True)]
    return {"mask": np.array(rows, bool).reshape(inputs["q"].shape)}


def compute_eq3(inputs: dict, p: dict) -> dict:
    """kind eq3: the scores and the selected action per row."""
    is_sum = p["value"] == "mean"
    pick = T.select_action_mean if is_sum else T.select_action
    scores, actions = [], []
    for v, n, c, C, u in zip(inputs["values"], inputs["eta"], inputs["candidate"], inputs["C"],
                             inputs["u"], strict=True):
        v, n, c = (np.ascontiguousarray(x) for x in (v, n, c))
        scores.append(T.ucb_scores(v, n, c, float(C), is_sum))
        actions.append(pick(v, n, c, float(C), float(u)))
    return {"scores": np.array(scores, np.float64).reshape(inputs["values"].shape),
            "action": np.array(actions, np.int64)}


KINDS = {"eq2": compute_eq2, "eq3": compute_eq3}


def _eq2(name: str, mode: str, doc: str, q, lam, eps, u_extra=None, u_pick=None) -> Case:
    q = np.atleast_2d(np.asarray(q, np.float64))
    K = len(q)

    def col(v, default):
        return np.broadcast_to(np.asarray(default if v is None else v, np.float64), (K,)).copy()

    inputs = {"q": q, "lam": col(lam, 0.5), "eps_A": col(eps, 0.3),
              "u_extra": col(u_extra, 1.0), "u_pick": col(u_pick, 0.0)}
    return Case(f"eq2.{mode}.{name}", "eq2", doc, {"mode": mode}, inputs,
                tolerances={"mask": exact()})


def eq2_cases(rng: np.random.Generator) -> list[Case]:
    q_neg = [[-3.0, -1.0, -2.0, -1.5], [-0.1, -0.2, -0.1, -5.0]]
    q_eq = [[0.7] * 4, [0.0] * 4, [-1.0] * 4]
    q_mix = [[1.0, 0.8, 0.79, -1.0, 0.5], [2.0, 1.9, 1.3, 1.29, 0.0]]
    rnd = np.round(rng.normal(0.5, 1.0, (64, 7)), 1)  # rounded: ties and equalities occur
    out = []
    for mode in ("offset", "probability"):
        out += [
            _eq2("all_negative", mode, "all Q < 0: the inequality admits nothing but the "
                 "argmax union keeps every maximiser", q_neg, 0.5, 0.3),
            _eq2("all_equal", mode, "all Q equal: every action is a maximiser", q_eq, 0.5, 0.3),
            _eq2("one_action", mode, "A = 1", [[0.3], [-2.0]], 0.5, 0.3, [0.0, 0.0]),
            _eq2("lambda_near_1", mode, "lambda = 1 - 1e-9: only near-maximal Q pass",
                 q_mix, 1.0 - 1e-9, [0.0, 0.0]),
            _eq2("random", mode, "random rows of 7 actions (Q rounded to 0.1)", rnd,
                 rng.choice([0.0, 0.5, 0.9], 64), rng.choice([0.0, 0.1, 0.3], 64),
                 rng.random(64), rng.random(64)),
        ]
    out += [
        _eq2("boundary", "offset", "Q(a) = lambda max Q + eps_A exactly: '>=' admits it",
             [[1.0, 0.8, 0.7999999999999999], [2.0, 1.0, 1.25]], [0.5, 0.5], [0.3, 0.0]),
        _eq2("extra", "probability", "u_extra < eps_A adds the outside action "
             "O[min(floor(u_pick |O|), |O| - 1)]; u_pick = 0 takes the first, u_pick -> 1 "
             "the last", [q_mix[0]] * 4, 0.5, 0.3, [0.0, 0.29, 0.1, 0.1],
             [0.0, 0.5, 0.9999999999, 0.34]),
        _eq2("no_extra", "probability", "u_extra >= eps_A (equality included) adds nothing; "
             "with no outside action nothing is added either",
             [q_mix[0], q_mix[0], [0.7] * 5], 0.5, 0.3, [0.3, 0.95, 0.0], [0.5, 0.5, 0.5]),
        _eq2("argmax_ties", "offset", "several maximisers, all below the threshold: every "
             "one is admitted, not only the first", [[-1.0, -0.5, -0.5, -2.0, -0.5],
                                                      [0.2, 0.1, 0.2, 0.2, -3.0]], 0.5, 0.3),
    ]
    return out


def _eq3(name: str, value: str, doc: str, values, eta, candidate, C, u) -> Case:
    values = np.asarray(values, np.float64)
    K = len(values)
    inputs = {"values": values, "eta": np.asarray(eta, np.int64),
              "candidate": np.asarray(candidate, bool),
              "C": np.broadcast_to(np.asarray(C, np.float64), (K,)).copy(),
              "u": np.broadcast_to(np.asarray(u, np.float64), (K,)).copy()}
    return Case(f"eq3.{value}.{name}", "eq3", doc, {"value": value}, inputs,
                tolerances={"scores": SCORE_TOL, "action": exact()},
                platform=("scores",))  # libm's log


def eq3_cases(rng: np.random.Generator) -> list[Case]:
    t4 = [True] * 4
    out = []
    for value in ("q", "mean"):
        m = 3.0 if value == "mean" else 1.0  # sums: the same means at eta = 3
        out += [
            _eq3("zero_counts", value, "eta = 0: unvisited candidates score +inf and go "
                 "first (ties by value, then u); log(0) never enters",
                 [[0.1, 0.9, 0.5, 0.2], [0.3, 0.3, 0.3, 0.3], [0.4, 0.1 * m, 0.2, 0.9 * m]],
                 [[0, 0, 0, 0], [0, 0, 0, 0], [0, 3, 0, 3]], [t4, t4, t4], 0.7,
                 [0.0, 0.8, 0.5]),
            _eq3("one_visit", value, "sum eta = 1: log 1 = 0, so the visited action's bonus is 0",
                 [[0.5, 0.2, 0.1, 0.3]],
                 [[0, 1, 0, 0]], [[False, True, False, False]], 0.7, 0.3),
            _eq3("ties", value, "equal scores break by value, then by the "
                 "floor(u n_ties)-th tied action in index order (u = 0 first, u -> 1 last)",
                 [[0.5 * m] * 4] * 3 + [[0.2 * m, 0.6 * m, 0.6 * m, 0.4 * m]],
                 [[3, 3, 3, 3]] * 4, [t4] * 4, 0.7, [0.0, 0.5, 0.9999999999, 0.99]),
            _eq3("non_candidates", value, "actions outside the candidate set score -inf, "
                 "visited or not", [[0.9 * m, 0.1 * m, 0.8 * m, 0.2 * m]] * 2,
                 [[3, 3, 0, 6], [3, 3, 3, 6]], [[False, True, False, True]] * 2, 0.7, 0.5),
        ]
        vals = np.round(rng.normal(0.5, 0.5, (64, 6)), 1)
        eta = rng.integers(0, 5, (64, 6)) * rng.integers(0, 2, (64, 1))
        if value == "mean":
            vals = vals * np.maximum(eta, 1)
        cand = rng.random((64, 6)) < 0.7
        cand[np.arange(64), rng.integers(0, 6, 64)] = True  # never empty
        out.append(_eq3("random", value, "random rows of 6 actions, some never visited",
                        vals, eta, cand, rng.choice([0.0, 0.7, 2.0], 64), rng.random(64)))
    return out


def build(rng: np.random.Generator) -> list[Case]:
    return eq2_cases(rng) + eq3_cases(rng)
