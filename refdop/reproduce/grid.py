"""The grid of the reproduction: which algorithms run on which task, with which config.

The paper's figures (Sec. 4.2-4.4) compare six algorithms on nav and fetch, and DOP,
vanilla-UCT and Q-CP on handover (Fig. 5), averaging 10 runs: the registry says which
(AlgoSpec.tasks of the entries whose role is 'paper'). New algorithms join through
the registry alone.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from refdop import algorithms
from refdop import config as cfg
from refdop.errors import RefdopError
from refdop.experiment.unit import Unit

TASKS = algorithms.TASKS
#: the relative cost of one iteration of a task, for the order of the units only: measured
#: with refdop.reproduce's units.jsonl, handover's physics is by far the slowest, nav's grid
#: the fastest
STEP_COST = {"nav": 1, "fetch": 5, "handover": 40}
DEFAULT_SEEDS = 10
#: settings the reproduction adds to a task's preset, before --set: the budget curves of
#: the planners (descents per decision) at the last iteration, where they are affordable.
#: On handover they cost 2.5 times the rest of its grid (measured: 83 min of work with
#: them, 24 without): DOP's planner draws a picture for every state its roll-outs reach, and
#: 51 descents per decision (1 + 2 + 3 + 5 + 10 + 30) reach 17 times as many as the
#: default 3. They ran on their own, into reproduction/handover-budgets/.
GRID_SETS = {"nav": ("eval_budgets=1,2,3,5,10,30",), "fetch": ("eval_budgets=1,2,3,5,10,30",),
             "handover": ()}


@dataclass(frozen=True)
class Grid:
    """Tasks, their configs and algorithms, and the seeds every (task, algo) runs."""

    tasks: tuple[str, ...]
    configs: dict[str, dict]
    algos: dict[str, tuple[str, ...]]
    seeds: tuple[int, ...]
    overrides: tuple[str, ...] = ()
    #: algo -> its own parameters' assignments (from --set)
    params: dict[str, tuple[str, ...]] = field(default_factory=dict, hash=False)

    def run_config(self, task: str, algo: str) -> dict:
        """The stored config of (task, algo)'s runs: the task's config and algo's params."""
        spec = algorithms.get(algo)
        return {**self.configs[task],
                **(cfg.to_dict(spec.make_params(list(self.params.get(algo, ()))))
                   if spec.params_type else {})}

    def units(self) -> list[Unit]:
        """Every unit, the longest first (the longest-processing-time rule), so that the
        sweep does not end on one long run while the other workers idle: tasks by
        iterations times STEP_COST, and in each task the algorithms in registry order (the
        method, the costliest planner, first)."""
        order = sorted(self.tasks, key=lambda t: -self.configs[t]["iterations"] * STEP_COST[t])
        rank = {a: k for k, a in enumerate(algorithms.names())}
        return [Unit(t, a, s, self.run_config(t, a)) for t in order
                for a in sorted(self.algos[t], key=lambda a: rank.get(a, len(rank)))
                for s in self.seeds]


def _names(values: list[str] | None, what: str) -> list[str] | None:
    """Accept 'a b' and 'a,b' alike; None stays None. Duplicates are an error."""
    if values is None:
        return None
    out = [v.strip() for text in values for v in text.split(",") if v.strip()]
    if not out:
        raise RefdopError(f"--{what} needs at least one name")
    dup = sorted({v for v in out if out.count(v) > 1})
    if dup:
        raise RefdopError(f"--{what} lists {dup[0]!r} twice")
    return out


def task_config(task: str, sets: list[str], iterations: int | None) -> cfg.Config:
    """The task's preset with GRID_SETS, the --set overrides and --iterations applied,
    validated."""
    config = cfg.with_overrides(cfg.preset(task), [*GRID_SETS[task], *sets])
    if iterations is not None:
        config = cfg.with_overrides(config, [f"iterations={iterations}"])
    return config


def make_grid(tasks: list[str] | None = None, algos: list[str] | None = None,
              seeds: int = DEFAULT_SEEDS, first_seed: int = 0, sets: list[str] = (),
              iterations: int | None = None) -> Grid:
    """The validated grid. `algos` None = each task's default set (refdop.algorithms.grid_algos: the
    paper's algorithms, the reference planners, the diagnostics); given, every task runs
    exactly those."""
    tasks = _names(tasks, "tasks") or list(TASKS)
    for t in tasks:
        if t not in TASKS:
            raise RefdopError(f"unknown task {t!r}; choose from {', '.join(TASKS)}")
    asked = _names(algos, "algos")
    registered = set(algorithms.names())
    for a in asked or ():
        if a not in registered:
            raise RefdopError(f"unknown algo {a!r}; choose from {', '.join(algorithms.names())}")
    if isinstance(seeds, bool) or not isinstance(seeds, int) or seeds < 1:
        raise RefdopError(f"--seeds must be an integer >= 1, got {seeds!r}")
    if isinstance(first_seed, bool) or not isinstance(first_seed, int) or first_seed < 0:
        raise RefdopError(f"--seed must be an integer >= 0, got {first_seed!r}")
    run = {t: tuple(asked if asked is not None else algorithms.grid_algos(t)) for t in tasks}
    everyone = [a for t in tasks for a in run[t]]
    core, own = algorithms.split_sets(list(sets), list(dict.fromkeys(everyone)))
    configs = {t: cfg.to_dict(task_config(t, core, iterations)) for t in tasks}
    for a in own:  # validated once, here, so that a bad value is refused up front
        algorithms.get(a).make_params(own[a])
    if not any(run.values()):
        raise RefdopError("no algorithm of the grid is registered; nothing to run")
    return Grid(tuple(tasks), configs, run, tuple(range(first_seed, first_seed + seeds)),
                tuple(sets),
                {a: tuple(v) for a, v in own.items()})
