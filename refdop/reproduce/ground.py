"""The numbers measured against ground truth: the exact optimum, Q against Q*, the budget.

    ground_truth_table(runs)   per algorithm at the last iteration: the planner reward, the
                               optimum on the same episodes, the share of the gap from the
                               random policy to the optimum it closes, and Q against Q*_gamma
                               on the evaluation's states (rank correlation, Eq. 2's recall
                               of an optimal action, the greedy action's regret)
    budget_table(runs)         every algorithm's budget curve: reward, simulator calls and
                               explored states per decision at each number of descents
    equal_calls(runs)          the curves read at common numbers of simulator calls per
                               decision (linear in log calls, never extrapolated), and who
                               is ahead at each; a planner whose calls do not grow with its
                               budget (one-step, DOP with no roll-outs...) is one point

All of them read refdop.reproduce.stats.Series; a quantity a run does not have (no exact
solver for handover, no Q for the UCT baselines) is a dash.
"""

from __future__ import annotations

import math

import numpy as np

from refdop import algorithms
from refdop.reproduce.stats import Series

NA = "–"
#: the simulator calls per decision at which the curves are compared
CALL_GRID = (10, 20, 50, 100, 200, 500, 1000, 2000, 5000, 10000, 20000, 50000)


def _table(header: list[str], rows: list[list[str]]) -> list[str]:
    return (["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
            + ["| " + " | ".join(r) + " |" for r in rows])


def _fmt(v: float, spec: str = ".2f") -> str:
    return format(v, spec) if math.isfinite(v) else NA


def _last(s: Series, col: str) -> float:
    v = s.data[col][:, -1]
    return float(np.nanmean(v)) if np.isfinite(v).any() else math.nan


def ground_truth_table(runs: dict[str, Series]) -> list[str]:
    """The table of the module docstring; [] when no run knows the optimum."""
    if not any(np.isfinite(s.data["optimum"]).any() for s in runs.values()):
        return []
    rows = []
    for algo, s in runs.items():
        rows.append([algorithms.label(algo), _fmt(_last(s, "reward")), _fmt(_last(s, "optimum")),
                     _fmt(_last(s, "gap_closed"), ".0%"), _fmt(_last(s, "q_spearman")),
                     _fmt(_last(s, "q_recall"), ".0%"), _fmt(_last(s, "q_regret"), ".3f"),
                     _fmt(_last(s, "planner_sim_calls"), ".0f")])
    return _table(["algorithm", "planner reward", "optimum", "gap closed",
                   "Q vs Q*: rank corr.", "Eq. 2 recall of an optimal action",
                   "greedy regret", "sim calls per decision"], rows)


def curve(s: Series) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(descents, mean calls, mean reward) [budgets] of one run's budget curve."""
    d = np.array(sorted(s.budget))
    calls = np.array([np.nanmean(s.budget[k]["sim_calls"]) for k in d])
    reward = np.array([np.nanmean(s.budget[k]["reward"]) for k in d])
    return d, calls, reward


def budget_table(runs: dict[str, Series]) -> list[str]:
    """The table of the module docstring; [] when no run has a budget curve."""
    have = {a: s for a, s in runs.items() if s.budget}
    if not have:
        return []
    budgets = sorted(set().union(*(set(s.budget) for s in have.values())))
    rows = []
    for algo, s in have.items():
        cells = []
        for d in budgets:
            p = s.budget.get(d)
            cells.append(NA if p is None else (
                f"{np.nanmean(p['reward']):.2f} ({np.nanmean(p['sim_calls']):.0f} / "
                f"{np.nanmean(p['states']):.0f})"))
        rows.append([algorithms.label(algo)] + cells)
    return _table(["algorithm"] + [f"{d} descent{'s' if d != 1 else ''}" for d in budgets],
                  rows)


def is_point(calls: np.ndarray) -> bool:
    """A planner whose simulator calls do not grow with its budget."""
    return len(calls) < 2 or not (np.diff(calls) > 0).all() or calls[0] <= 0


def read_at(calls: np.ndarray, reward: np.ndarray, c: float) -> float:
    """The curve's reward at `c` calls per decision, linear in log calls between its
    points; NaN outside them (or where its calls do not grow with the budget)."""
    if is_point(calls):
        return math.nan
    if not calls[0] <= c <= calls[-1]:
        return math.nan
    return float(np.interp(math.log(c), np.log(calls), reward))


def equal_calls(runs: dict[str, Series]) -> list[str]:
    """The comparison at equal simulator calls (module docstring), as Markdown lines."""
    have = {a: curve(s) for a, s in runs.items() if s.budget}
    if not have:
        return []
    grid = [c for c in CALL_GRID
            if sum(math.isfinite(read_at(k[1], k[2], c)) for k in have.values()) >= 2]
    lines = []
    if grid:
        rows, best = [], {}
        for c in grid:
            vals = {a: read_at(k[1], k[2], c) for a, k in have.items()}
            vals = {a: v for a, v in vals.items() if math.isfinite(v)}
            best[c] = max(vals, key=vals.get)
        for algo, (_, calls, reward) in have.items():
            cells = []
            for c in grid:
                v = read_at(calls, reward, c)
                cells.append(NA if not math.isfinite(v) else
                             (f"**{v:.2f}**" if best[c] == algo else f"{v:.2f}"))
            if any(c != NA for c in cells):
                rows.append([algorithms.label(algo)] + cells)
        lines += _table(["algorithm"] + [f"{c} calls" for c in grid], rows) + [""]
        lines += ["Ahead at equal simulator calls per decision: " + "; ".join(
            f"{c}: {algorithms.label(best[c])}" for c in grid) + "."]
    for algo, (_, calls, reward) in ((a, k) for a, k in have.items() if is_point(k[1])):
        c = float(np.mean(calls))
        others = {a: read_at(k[1], k[2], c) for a, k in have.items() if a != algo}
        others = {a: v for a, v in others.items() if math.isfinite(v)}
        text = f"{algorithms.label(algo)} is one point: {np.mean(reward):.2f} with {c:.0f} calls"
        if others:
            top = max(others, key=others.get)
            text += (f"; at that budget the best curve is {algorithms.label(top)} "
                     f"({others[top]:.2f})")
        lines.append("- " + text + ".")
    return lines
