"""REPRODUCTION.md: what was run, what came out, and how it compares with the paper.

Sections: the verdicts in one line; the machine and the wall time (with each run's
wall time by task and algorithm); the configs; per task a table (final planner and
policy reward, success, explored states and their ratio to vanilla-UCT, the
planner's states per decision) and the two figures; the deviations from the paper;
the claims, part by part (refdop.reproduce.claims); which seeds chose what; notes on
what was skipped or failed. The verdicts, the deviations and the seeds are marked
blocks (refdop.reproduce.blocks), the very text README.md and PAPER_NOTES.md show, and
`python -m refdop.reproduce.docs` regenerates them in place from results.jsonl.
"""

from __future__ import annotations

import json
import math
import os
import platform

import numpy as np

from refdop import __version__, algorithms
from refdop import config as cfg
from refdop.reproduce import blocks, ground
from refdop.reproduce.grid import Grid
from refdop.reproduce.stats import Series

NA = "–"


def machine() -> dict:
    """Where this ran: platform, processor, cores, Python and NumPy versions."""
    return {"platform": platform.platform(), "processor": platform.processor() or
            platform.machine(), "cpu_count": os.cpu_count(),
            "python": platform.python_version(), "numpy": np.__version__,
            "refdop": __version__}


def _pm(m: float, s: float, digits: int = 2) -> str:
    if not math.isfinite(m):
        return NA
    return f"{m:.{digits}f} ± {s:.{digits}f}"


def _cell(text: str) -> str:
    return text.replace("|", "\\|").replace("\n", " ")


def _table(header: list[str], rows: list[list[str]]) -> list[str]:
    out = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    out += ["| " + " | ".join(_cell(c) for c in r) + " |" for r in rows]
    return out


def _secs(s: float) -> str:
    return f"{s:.0f} s ({s / 60:.1f} min)" if s >= 60 else f"{s:.1f} s"


def task_table(runs: dict[str, Series]) -> list[str]:
    """One row per algorithm: the final iteration, mean ± std over seeds."""
    ref = runs.get(algorithms.STATES_REFERENCE)
    ref_states = ref.final("states")[0] if ref is not None else math.nan
    rows = []
    for algo, s in runs.items():
        states = s.final("states")
        ratio = states[0] / ref_states if ref_states and math.isfinite(ref_states) else math.nan
        succ = s.final("success")[0]
        rows.append([algorithms.label(algo), str(s.n), _pm(*s.final("reward")),
                     _pm(*s.final("policy")), f"{succ:.0%}" if math.isfinite(succ) else NA,
                     _pm(*states, digits=0), f"{ratio:.2f}" if math.isfinite(ratio) else NA,
                     _pm(*s.final("planner_states"), digits=1)])
    return _table(["algorithm", "seeds", "planner reward", "policy reward", "planner success",
                   "explored states",
                   f"states / {algorithms.label(algorithms.STATES_REFERENCE)}",
                   "planner states per decision"],
                  rows)


def ground_section(task: str, runs: dict[str, Series]) -> list[str]:
    """The last iteration against the exact optimum (refdop.reproduce.ground)."""
    table = ground.ground_truth_table(runs)
    if not table:
        return [f"{task} has no exact solver (its states cannot be enumerated): no optimum "
                "and no Q* here.", ""]
    return [f"Against the exact optimum of {task} (refdop.exact; means over seeds, Q on the "
            "evaluation's states):", ""] + table + [""]


def budget_section(task: str, runs: dict[str, Series], budgets: str = "") -> list[str]:
    """The budget curves at the last iteration: the table and equal-calls comparison; when
    the config sets no `budgets` (eval_budgets), how to run them."""
    table = ground.budget_table(runs)
    if not table and not budgets:
        return [f"No budget curve: this grid does not set `eval_budgets` on {task} "
                "(`GRID_SETS` in refdop/reproduce/grid.py says why). `python -m "
                f"refdop.reproduce --tasks {task} --set eval_budgets=1,2,3,5,10,30` runs "
                "one.", ""]
    if not table:
        return []
    return ([f"#### {task}: the planners against their budget", "",
             "The last iteration's planner at each number of descents per decision: reward "
             "(simulator calls / explored states per decision), means over seeds.", ""]
            + table + ["", "Read at equal simulator calls per decision (linear in log calls "
                       "between measured budgets, never beyond them; the best in bold):", ""]
            + ground.equal_calls(runs) + [""])


def _value(v) -> str:
    return f"{v:.6g}" if isinstance(v, float) else str(v)


def config_section(grid: Grid) -> list[str]:
    defaults = cfg.to_dict(cfg.Config())
    keys = [k for k in defaults if any(grid.configs[t][k] != defaults[k] for t in grid.tasks)]
    lines = ["## Configs", "",
             "Each task runs its preset (`refdop.config.preset`)"
             + (", with `--set " + " --set ".join(grid.overrides) + "`" if grid.overrides
                else "") + ": the paper's values where the paper gives one (Sec. 4.1-4.4), "
             "except the deviations listed below, and our readings where it gives none "
             "(PAPER_NOTES.md, section 2). The keys that differ from the defaults:", ""]
    rows = [[f"`{k}`", _value(defaults[k])] + [_value(grid.configs[t][k]) for t in grid.tasks]
            for k in keys]
    lines += _table(["key", "default"] + list(grid.tasks), rows) if rows else ["(none)"]
    lines += ["", "<details><summary>Every key of every task's config</summary>", "", "```json",
              json.dumps({t: grid.configs[t] for t in grid.tasks}, indent=1, sort_keys=True),
              "```", "", "</details>", ""]
    return lines


def time_section(runs_by_task: dict[str, dict[str, Series]], wall: dict) -> list[str]:
    m = wall["machine"]
    lines = ["## Machine and wall time", "",
             f"- machine: {m['platform']}, {m['processor']}, {m['cpu_count']} CPU(s); Python "
             f"{m['python']}, NumPy {m['numpy']}, refdop {m['refdop']}",
             f"- executor: {wall['executor']}"
             + (f"; the runs ran on {', '.join(wall['hosts'])}" if wall.get("hosts") else ""),
             f"- wall time of this invocation: {_secs(wall['seconds'])}, for "
             f"{wall['ran']} run(s); {wall['resumed']} run(s) were already in results.jsonl"]
    earlier = wall.get("earlier", [])
    if earlier:
        total = wall["seconds"] + sum(e["seconds"] for e in earlier)
        lines.append(f"- wall time over all {len(earlier) + 1} invocations in this directory: "
                     f"{_secs(total)}")
    compute = sum(float(s.seconds.sum()) for r in runs_by_task.values() for s in r.values())
    lines += [f"- compute time, the sum of every run's wall time in its worker: {_secs(compute)}",
              "", "Time per run: wall time (the sum of its iterations' `timing.total`) and the "
              "CPU time of its worker process (`units.jsonl`; lower than the wall time when "
              "other processes shared the cores):", ""]
    units = wall.get("units", {})
    rows = []
    for t, r in runs_by_task.items():
        for a, s in r.items():
            cpu = [units[(t, a, seed)]["cpu_seconds"] for seed in s.seeds if (t, a, seed) in units]
            rows.append([t, algorithms.label(a), str(s.n), f"{s.seconds.mean():.1f}",
                         f"{s.seconds.max():.1f}", f"{np.mean(cpu):.1f}" if cpu else NA])
    lines += _table(["task", "algorithm", "runs", "mean wall s", "max wall s", "mean CPU s"],
                    rows) + [""]
    return lines


def claims_section(ctx: blocks.Context) -> list[str]:
    """The deviations, the claims part by part, and the seeds: marked blocks."""
    return (["## Deviations from the paper", ""]
            + blocks.wrap("deviations", blocks.deviations(ctx)) + [""]
            + blocks.wrap("claims-full", blocks.claims_full(ctx)) + ["", "## Seeds", ""]
            + blocks.wrap("seeds", blocks.seeds(ctx)) + [""])


def write(path: str, grid: Grid, runs_by_task: dict[str, dict[str, Series]],
          figures: dict[str, tuple[str, str]], verdicts, wall: dict,
          command: str, notes: list[str]) -> None:
    """Write REPRODUCTION.md to `path`; figure paths are made relative to it. `verdicts`
    is the judgement of the runs (refdop.reproduce.judge.judge_all)."""
    here = os.path.dirname(os.path.abspath(path))
    ctx = blocks.Context(runs_by_task, verdicts, blocks.read_choices(), blocks.CHOICES)
    lines = ["# Reproducing DOP (Riccio, Capobianco, Nardi, AAMAS 2018)", "",
             f"Generated by `{command}`; do not edit, run it again. Every number below is "
             f"read from `results.jsonl` ({len(grid.seeds)} seed(s) per algorithm and task).",
             ""]
    lines += blocks.wrap("claims-count", blocks.claims_count(ctx)) + [""]
    lines += time_section(runs_by_task, wall)
    lines += config_section(grid)
    lines += ["## Results", ""]
    for t, runs in runs_by_task.items():
        n_it = grid.configs[t]["iterations"]
        lines += [f"### {t} ({n_it} iteration{'s' if n_it != 1 else ''})", ""]
        if not runs:
            lines += ["No run of this task finished.", ""]
            continue
        lines += task_table(runs) + [""]
        lines += ground_section(t, runs)
        for fig in figures.get(t, ()):
            rel = os.path.relpath(os.path.abspath(fig), here)
            lines += [f"![{t}: {os.path.basename(fig)}]({rel})", ""]
        lines += budget_section(t, runs, grid.configs[t]["eval_budgets"])
    lines += claims_section(ctx)
    if notes:
        lines += ["## Notes", ""] + [f"- {n}" for n in notes] + [""]
    text = "\n".join(lines)
    from refdop.storage.outdir import write_atomic

    write_atomic(path, text.encode("utf-8"))


def command_line(argv: list[str]) -> str:
    return " ".join(["python -m refdop.reproduce", *argv])

