"""The numbers of one (task, algo) over seeds, read back from results.jsonl.

Metric names (refdop.experiment.harness.iteration_metrics); a key missing from older lines, or
None where it does not apply, reads as NaN, and the fallbacks keep the figures and
tables meaningful:

    planner reward   planner_reward, else reward (the headline: the planner's when it ran)
    policy reward    policy_reward, else reward when no planner evaluation ran
    success          planner_success, else success
    explored states  states_explored (cumulative over the run), states_new (iteration i's)
    per decision     planner_states, planner_sim_calls (the planner's searches)
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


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


COLUMNS = {
    "reward": planner_reward,
    "policy": policy_reward,
    "success": planner_success,
    "states": lambda m: _num(m.get("states_explored")),
    "new": lambda m: _num(m.get("states_new")),
    "floor": lambda m: _num(m.get("random_policy_reward")),
    "planner_states": lambda m: _num(m.get("planner_states")),
    "planner_sim_calls": lambda m: _num(m.get("planner_sim_calls")),
}


@dataclass(frozen=True)
class Series:
    """One (task, algo): every column as an array [seeds, iterations]; `seconds` [seeds]
    is each run's wall time (the sum of its iterations' timing.total)."""

    task: str
    algo: str
    seeds: tuple[int, ...]
    data: dict[str, np.ndarray]
    seconds: np.ndarray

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


def _nanreduce(fn, a: np.ndarray) -> np.ndarray:
    out = np.full(a.shape[1], np.nan)
    ok = ~np.isnan(a).all(0)
    if ok.any():
        out[ok] = fn(a[:, ok], axis=0)
    return out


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
    return Series(task, algo, tuple(done), data, secs)
