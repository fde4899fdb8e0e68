"""Fixed, seeded search workloads shared by the search tests and the JIT-parity check.

`python tests/searchcase.py OUT.npz [all|cases|plans]` runs the cases of `CASES` and/or
`PLANS` and saves every tree array, counter, executed and roll-out transition, trace
and planner decision, so a test can run it with and without NUMBA_DISABLE_JIT=1 and
compare.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from functools import cache

import numpy as np

import sims
from refdop import algorithms
from refdop import config as cfg
from refdop.agent.planner import SearchPlanner
from refdop.search import QRows, Search, SearchParams


def fake_q(sim):
    """A deterministic stand-in for Q_theta: a fixed function of the state key, with
    (almost) no ties within a row."""
    def q(states):
        keys = sim.keys(states)
        a = np.arange(sim.n_actions)
        return np.sin(keys[:, None] * 0.0137 + a[None, :] * 1.3) * 1.5
    return q


def ties_q(sim):
    """A stand-in Q with many equal values: three levels, so Eq. 2 admits whole groups
    of maximisers and Eq. 3's tie-break decides."""
    def q(states):
        keys = sim.keys(states)
        a = np.arange(sim.n_actions)
        return ((keys[:, None] * 31 + a[None, :] * 17) % 3) / 2.0
    return q


Q_KINDS = {"distinct": fake_q, "ties": ties_q}


def params_of(**overrides) -> SearchParams:
    """The search's view of the default Config with `overrides`."""
    return SearchParams.from_config(cfg.Config(**overrides))


def rule_of(algo: str) -> str:
    """The candidate rule of a registered search-based algorithm."""
    return algorithms.get(algo).rule


#: every registered algorithm that plans with the UCT_DOP search
SEARCH_ALGOS = [n for n in algorithms.names() if algorithms.get(n).rule]


@dataclass(frozen=True)
class Case:
    """One seeded workload: `calls` searches of one run from reset states."""

    task: str
    rule: str
    rollout: str
    eps_mode: str = "offset"
    noise: float = 0.05
    q: str = "distinct"
    calls: int = 2
    H: int = 3
    M: int = 2
    cap: int = 3
    descents: int = 2
    capacity: int = 8  # tiny: the tree fills and grows
    seed: int = 0
    lam: float = 0.5

    @property
    def name(self) -> str:
        return (f"{self.task}.{self.rule}.{self.rollout}.{self.eps_mode}.{self.noise}."
                f"{self.q}")

    def params(self) -> SearchParams:
        return params_of(H=self.H, M=self.M, rollout_cap=self.cap, descents=self.descents,
                         eps_mode=self.eps_mode, dataset_rollouts=True)


@cache
def make_sim(task: str, noise: float):
    return sims.make(task, noise=noise)


def run_case(case: Case, q_rows: QRows | None = None, trace: bool = True):
    """(sim, search, results) of one case; `q_rows` replaces the case's own (empty) rows."""
    sim = make_sim(case.task, case.noise)
    rng = np.random.default_rng(case.seed)
    search = Search(sim, case.rule, case.params(), capacity=case.capacity)
    needs_q = case.rule == "admissible" or case.rollout == "q"
    q = q_rows if q_rows is not None else (
        QRows(Q_KINDS[case.q](sim), sim.n_actions, sim) if needs_q else None)
    results = []
    for _ in range(case.calls):
        s = sim.reset(rng)
        search.start_iteration()
        results.append(search.run(s, case.lam, rng, q=q, rollout=case.rollout, trace=trace))
    return sim, search, results


#: the parity workload: every task, every rule, both Eq. 2 readings, two noise levels,
#: distinct Q and Q with many ties
CASES = [c for task in sorted(sims.TASKS) for c in (
    Case(task, "admissible", "q", "offset", 0.05, "distinct"),
    Case(task, "admissible", "q", "probability", 0.3, "ties"),
    Case(task, "admissible", "random", "offset", 0.3, "ties"),
    Case(task, "all", "tree", "offset", 0.05),
    Case(task, "one-random", "random", "probability", 0.3),
)]


@dataclass(frozen=True)
class Plan:
    """K planner decisions of SearchPlanner (fresh trees, Q rows filled on demand)."""

    task: str
    rule: str
    rollout: str
    eps_mode: str = "probability"
    noise: float = 0.3
    q: str = "ties"
    K: int = 2
    seed: int = 4

    @property
    def name(self) -> str:
        return f"plan.{self.task}.{self.rule}.{self.rollout}.{self.eps_mode}.{self.q}"


PLANS = [p for task in sorted(sims.TASKS) for p in (
    Plan(task, "admissible", "q"),
    Plan(task, "admissible", "q", "offset", 0.05, "distinct"),
    Plan(task, "all", "tree", "offset", 0.05),
    Plan(task, "one-random", "random"),
)]


class Recorded:
    """q_fn with a record of every state it was asked for (`states`) and of its calls."""

    def __init__(self, q_fn):
        self.q_fn, self.calls, self.seen = q_fn, 0, []

    def __call__(self, states):
        self.calls += 1
        self.seen.append(np.array(states))
        return self.q_fn(states)

    @property
    def states(self) -> np.ndarray:
        return np.concatenate(self.seen)


def planner_of(plan: Plan, prefill: np.ndarray | None = None):
    """(planner, its recorded q_fn or None, decision states); the 'tree' roll-out reads a
    short training run's tree. With `prefill` (states [n, S]), the planner's Q rows
    hold those states' rows before it plans."""
    sim = make_sim(plan.task, plan.noise)
    params = params_of(H=3, M=2, rollout_cap=3, descents=2, eps_mode=plan.eps_mode)
    needs_q = plan.rule == "admissible" or plan.rollout == "q"
    q_fn = Recorded(Q_KINDS[plan.q](sim)) if needs_q else None
    policy_tree = None
    if plan.rollout == "tree":
        policy_tree = run_case(Case(plan.task, "all", "tree", calls=1), trace=False)[1].tree
    planner = SearchPlanner(sim, plan.rule, params, q_fn, 0.5, plan.rollout, policy_tree)
    if prefill is not None:
        planner.q.fill(prefill)
        q_fn.calls = 0
    rng = np.random.default_rng(plan.seed)
    states = np.stack([sim.reset(rng) for _ in range(plan.K)])
    return planner, q_fn, states


def run_plan(plan: Plan, prefill: np.ndarray | None = None):
    """The decisions of two act calls (the planner's Q rows persist between them), its
    counters, and the recorded q_fn."""
    planner, q_fn, states = planner_of(plan, prefill)
    rng = np.random.default_rng(plan.seed + 1)
    a = planner.act(states, rng)
    b = planner.act(states[::-1].copy(), rng)
    return {"actions": np.concatenate([a, b]),
            "counts": np.array([planner.decisions, planner.states_explored,
                                planner.sim_calls])}, q_fn


TRACE_FIELDS = ("node", "value", "eta", "mask", "expanded", "scores", "action", "s2", "r",
                "t", "G", "backed")


def case_arrays(case: Case) -> dict[str, np.ndarray]:
    """Everything a case computes, by name: the tree, the counters, the transitions, the
    traces and the uniforms."""
    _, search, results = run_case(case)
    out = {f"tree/{k}": v for k, v in search.tree.arrays().items()}
    out["counts"] = np.array([search.explored.total, search.generated.total,
                              search.nodes_expanded, search.sim_calls, search.tree.n_nodes])
    out["candidates_mean"] = np.array([search.candidates_mean()])
    for j, r in enumerate(results):
        for part in ("executed", "rollouts"):
            for f in ("states", "actions", "rewards", "next_states", "terminals"):
                out[f"{j}/{part}/{f}"] = getattr(getattr(r, part), f)
        for f in TRACE_FIELDS:
            out[f"{j}/trace/{f}"] = getattr(r.trace, f)
        out[f"{j}/uniforms"] = r.uniforms
    return out


def dump(path, cases=None, plans=None) -> None:
    out = {}
    for case in CASES if cases is None else cases:
        out.update({f"{case.name}/{k}": v for k, v in case_arrays(case).items()})
    for plan in PLANS if plans is None else plans:
        out.update({f"{plan.name}/{k}": v for k, v in run_plan(plan)[0].items()})
    np.savez(path, **out)


if __name__ == "__main__":
    part = sys.argv[2] if len(sys.argv) > 2 else "all"
    dump(sys.argv[1], None if part in ("all", "cases") else [],
         None if part in ("all", "plans") else [])
