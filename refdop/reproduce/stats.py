"""The numbers of one (task, algo) over seeds, read back from results.jsonl.

Metric names (refdop.experiment.harness.iteration_metrics); a key missing from older lines, or
None where it does not apply, reads as NaN, and the fallbacks keep the figures and
tables meaningful:

    planner reward   planner_reward, else reward (the headline: the planner's when it ran)
    policy reward    policy_reward, else reward when no planner evaluation ran
    success          planner_success, else success
    explored states  states_explored (cumulative over the run), states_new (iteration i's)
    generated        states_generated (every state a search produced, roll-outs included)
    per decision     planner_states, planner_sim_calls (the planner's searches)
    samples          dataset (the training set the learner holds, D^{0:i} for DOP)
    floor            random_policy_reward (a uniform random policy on the same episodes)
    optimum          optimal_reward (the exact optimum on the same episodes; refdop.exact)
    gap closed       gap_closed, (planner - floor) / (optimum - floor)
    Q against Q*     exact_spearman_eval, exact_recall_eval, exact_regret_eval,
                     exact_mae_eval (on the evaluation's states)
    budget curve     budget_curve of the last iteration: the planner at other budgets
                     (`Series.budget`)

Two spreads, for two purposes. `Series.std` (tables, figures) is the population std
(ddof = 0) of the runs, the spread refdop.run prints; the paired tests of the claims
(refdop.reproduce.paired) use the sample std (ddof = 1) of the per-seed statistic.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from refdop import algorithms


def _num(x) -> float:
    return float(x) if isinstance(x, (int, float)) and not isinstance(x, bool) else math.nan


def planner_reward(m: dict) -> float:
    v = _num(m.get("planner_reward"))
    return v if math.isfinite(v) else _num(m.get("reward"))


def policy_reward(m: dict) -> float:
    v = _num(m.get("policy_reward"))
    if math.isfinite(v) or math.isfinite(_num(m.get("planner_reward"))):
        return v
    return _num(m.get("reward"))  # no planner evaluation: the headline is the policy's


def planner_success(m: dict) -> float:
    v = _num(m.get("planner_success"))
    return v if math.isfinite(v) else _num(m.get("success"))


def _key(name: str):
    return lambda m: _num(m.get(name))


COLUMNS = {
    "reward": planner_reward,
    "policy": policy_reward,
    "success": planner_success,
    "states": _key("states_explored"),
    "new": _key("states_new"),
    "generated": _key("states_generated"),
    "floor": _key("random_policy_reward"),
    "planner_states": _key("planner_states"),
    "planner_sim_calls": _key("planner_sim_calls"),
    "samples": _key("dataset"),
    "optimum": _key("optimal_reward"),
    "gap_closed": _key("gap_closed"),
    "q_spearman": _key("exact_spearman_eval"),
    "q_recall": _key("exact_recall_eval"),
    "q_regret": _key("exact_regret_eval"),
    "q_mae": _key("exact_mae_eval"),
    "vs_onestep": _key("planner_vs_onestep"),
    "vs_optimal": _key("planner_vs_optimal"),
}
#: a budget curve's point: its keys in results.jsonl, by the names Series.budget uses
BUDGET_KEYS = {"reward": "reward", "sim_calls": "sim_calls_per_decision",
               "states": "states_per_decision"}


@dataclass(frozen=True)
class Series:
    """One (task, algo): every column as an array [seeds, iterations]; `seconds` [seeds]
    is each run's wall time (the sum of its iterations' timing.total); `budget` maps a
    number of descents per decision to {reward, sim_calls, states: [seeds]}, the last
    iteration's budget curve (empty when no seed recorded one)."""

    task: str
    algo: str
    seeds: tuple[int, ...]
    data: dict[str, np.ndarray]
    seconds: np.ndarray
    budget: dict[int, dict[str, np.ndarray]] = field(default_factory=dict)

    @property
    def n(self) -> int:
        return len(self.seeds)

    @property
    def iterations(self) -> int:
        return self.data["reward"].shape[1]

    def mean(self, col: str) -> np.ndarray:
        """[iterations] mean over seeds (NaN where the metric is absent)."""
        return _nanreduce(np.nanmean, self.data[col])

    def std(self, col: str) -> np.ndarray:
        """[iterations] standard deviation over seeds (population, ddof = 0)."""
        return _nanreduce(np.nanstd, self.data[col])

    def final(self, col: str) -> tuple[float, float]:
        """(mean, std) over seeds at the last iteration."""
        return float(self.mean(col)[-1]), float(self.std(col)[-1])

    def at(self, col: str, when: str, first: int = 1) -> dict[int, float]:
        """{seed: value} of `col`: 'last' the last iteration, 'initial' the first,
        'first' the mean over iterations 1 .. min(first, I); NaN dropped."""
        a = self.data[col]
        if when == "last":
            v = a[:, -1]
        elif when == "initial":
            v = a[:, 0]
        elif when == "first":
            k = max(1, min(first, a.shape[1]))
            v = _rowmean(a[:, :k])
        else:
            raise ValueError(f"when must be 'last', 'initial' or 'first', got {when!r}")
        return {s: float(x) for s, x in zip(self.seeds, v, strict=True) if math.isfinite(x)}


def _rowmean(a: np.ndarray) -> np.ndarray:
    out = np.full(a.shape[0], np.nan)
    ok = np.isfinite(a).all(1)
    out[ok] = a[ok].mean(1)
    return out


def _nanreduce(fn, a: np.ndarray) -> np.ndarray:
    out = np.full(a.shape[1], np.nan)
    ok = ~np.isnan(a).all(0)
    if ok.any():
        out[ok] = fn(a[:, ok], axis=0)
    return out


def pair(a: dict[int, float], b: dict[int, float]) -> tuple[list[int], np.ndarray, np.ndarray]:
    """The seeds both {seed: value} maps hold, and their values [n] in seed order."""
    seeds = sorted(set(a) & set(b))
    return seeds, np.array([a[s] for s in seeds]), np.array([b[s] for s in seeds])


def series(stored: dict, task: str, algo: str, seeds, iterations: int) -> Series | None:
    """The Series of the seeds whose runs are complete in `stored` (ResultsFile.load()),
    or None when no seed is."""
    done = [s for s in seeds
            if set(stored.get((task, algo, s), {})) >= set(range(1, iterations + 1))]
    if not done:
        return None
    data = {}
    for col, fn in COLUMNS.items():
        data[col] = np.array([[fn(stored[(task, algo, s)][i].metrics)
                               for i in range(1, iterations + 1)] for s in done])
    secs = np.array([sum(stored[(task, algo, s)][i].seconds for i in range(1, iterations + 1))
                     for s in done])
    curves = [stored[(task, algo, s)][iterations].metrics.get("budget_curve") for s in done]
    return Series(task, algo, tuple(done), data, secs, budget_points(curves))


def budget_points(curves: list) -> dict[int, dict[str, np.ndarray]]:
    """{descents: {reward, sim_calls, states: [seeds]}} from each seed's budget_curve
    (a list of points, or None); a budget counts only when every seed has it."""
    if not curves or any(not isinstance(c, list) for c in curves):
        return {}
    by_seed = [{int(p["descents"]): p for p in c if isinstance(p, dict) and "descents" in p}
               for c in curves]
    common = sorted(set.intersection(*(set(d) for d in by_seed)))
    return {d: {name: np.array([_num(b[d].get(key)) for b in by_seed])
                for name, key in BUDGET_KEYS.items()} for d in common}


def runs_from_stored(stored: dict) -> dict[str, dict[str, Series]]:
    """{task: {algo: Series}} of everything in `stored`, tasks and algorithms in registry
    order: a task's iterations are the most any of its runs stored, and only complete
    runs count."""
    tasks = {k[0] for k in stored}
    out: dict[str, dict[str, Series]] = {}
    for task in [t for t in algorithms.TASKS if t in tasks] + sorted(tasks - set(
            algorithms.TASKS)):
        keys = [k for k in stored if k[0] == task]
        n_it = max(max(stored[k]) for k in keys)
        seeds = sorted({k[2] for k in keys})
        found = {k[1] for k in keys}
        order = [a for a in algorithms.names() if a in found] + sorted(
            found - set(algorithms.names()))
        runs = {a: series(stored, task, a, seeds, n_it) for a in order}
        out[task] = {a: s for a, s in runs.items() if s is not None}
    return out


def load_runs(path: str) -> dict[str, dict[str, Series]]:
    """{task: {algo: Series}} of a results.jsonl file (refdop.storage.results)."""
    from refdop.storage.results import ResultsFile

    keep = {"planner_reward", "reward", "policy_reward", "planner_success", "success",
            "states_explored", "states_new", "states_generated", "random_policy_reward",
            "planner_states", "planner_sim_calls", "dataset", "optimal_reward", "gap_closed",
            "exact_spearman_eval", "exact_recall_eval", "exact_regret_eval", "exact_mae_eval",
            "planner_vs_onestep", "planner_vs_optimal", "budget_curve"}
    return runs_from_stored(ResultsFile(path).load(
        keep=lambda m: {k: v for k, v in m.items() if k in keep}))
