"""The readings study: every reading of the paper that decides a result, measured.

    python benchmarks/study.py learning --task fetch --seeds 100-104 [--rows a,b] [--workers 2]
    python benchmarks/study.py planning --task nav --seeds 100-104
    python benchmarks/study.py report --task fetch             # tables only, from what ran

Each row is one reading: a set of config overrides (`--set`) and the algorithms it
concerns. A row runs through `python -m refdop.reproduce` into
study/<study>-<task>-<seeds>/<row>/ (resumable, every core), and the report
docs/study-<study>-<task>.md tabulates, per row and algorithm, the final planner reward
(mean, sample std), the learning (last iteration minus first), the explored states, the
share of the gap from the random policy to the optimum that the planner closes, the
disagreement with one-step lookahead and with the optimal action, and Q against the
exact Q*_gamma (rank correlation, Eq. 2's recall of an optimal action, the greedy
action's regret) on the evaluation's states, where the exact solver exists.

Two studies:
    learning   why DOP's learning shows or not: the data per iteration, the UPDATE, the
               image, the lambda schedule and eps_A, roll-out aggregation, and DOP with
               the exact Q (the default row)
    planning   why the searches plan as they do against one-step lookahead: the root
               choice, the roll-outs' length and policy, M, and the budget curve

Seed discipline: readings are chosen on held-out seeds (100 and up); what a chosen
reading gives is then reported on seeds 0-9 (benchmarks/study.py ... --seeds 0-9).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
from dataclasses import dataclass

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

from refdop import algorithms  # noqa: E402


@dataclass(frozen=True)
class Row:
    name: str
    sets: tuple[str, ...]
    algos: tuple[str, ...]  # empty: the study's algorithms for the task
    why: str


SEARCH = ("dop", "vanilla-uct", "random-uct", "qcp")


def study_algos(study: str, task: str) -> tuple[str, ...]:
    """The algorithms a study's default row runs on `task` (the registry's tasks)."""
    names = SEARCH + ("one-step", "optimal") + (("dop-exact-q",) if study == "learning" else ())
    return tuple(a for a in names if task in algorithms.get(a).tasks)


def learning_rows(task: str) -> list[Row]:
    size = {"nav": ("obs_size=32",), "fetch": ("obs_size=16", "obs_size=48"),
            "handover": ("obs_size=16", "obs_size=48")}[task]
    dop = ("dop",)
    rows = [Row("default", (), (), "the defaults; every algorithm of the study")]
    rows += [Row("T=30", ("T=30",), dop, "three times the search calls, so three times the "
                 "transitions per iteration"),
             Row("descents=3", ("descents=3",), dop, "three descents per training search "
                 "call: three times the executed transitions, and deeper statistics"),
             Row("passes=5", ("passes=5",), dop, "a quarter of the UPDATE's passes"),
             Row("passes=60", ("passes=60",), dop, "three times the UPDATE's passes"),
             Row("lr=1e-3", ("lr=0.001",), dop, "a third of the learning rate"),
             Row("lr=1e-2", ("lr=0.01",), dop, "three times the learning rate")]
    rows += [Row(s, (s,), dop, "another image size: does the picture show what Q needs?")
             for s in size]
    rows += [Row("lambda0=0.2", ("lambda0=0.2",), dop, "a lower threshold of Eq. 2: more "
                 "admissible actions"),
             Row("lambda_step=0", ("lambda_step=0",), dop, "lambda fixed at 0.5"),
             Row("eps_A=0", ("eps_A=0",), dop, "no random admissible action"),
             Row("eps_A=0.6", ("eps_A=0.6",), dop, "twice the paper's eps_A"),
             Row("eps_mode=offset", ("eps_mode=offset",), dop, "eps_A as Eq. 2's offset"),
             Row("dataset_rollouts", ("dataset_rollouts=true",), dop, "the roll-outs' "
                 "transitions aggregated too")]
    return rows


def planning_rows(task: str) -> list[Row]:
    return [Row("default", ("eval_budgets=1,2,3,5,10,30",), (), "the defaults, and the "
                "budget curve at the last iteration"),
            Row("eval_root=visits", ("eval_root=visits",), SEARCH, "the root action with "
                "the most visits"),
            Row("eval_root=reward", ("eval_root=reward",), SEARCH, "the root action with the "
                "best sampled immediate reward over the expanded edges, the rewards step (a) "
                "paid for"),
            Row("rollout_cap=0", ("rollout_cap=0",), SEARCH, "no roll-outs: a leaf is "
                "worth 0, the returns are the path's rewards"),
            Row("rollout_cap=1", ("rollout_cap=1",), SEARCH, "roll-outs of one step"),
            Row("rollout_cap=3", ("rollout_cap=3",), SEARCH, "roll-outs of three steps"),
            Row("rollout_policy=random", ("rollout_policy=random",), SEARCH, "uniformly "
                "random roll-outs instead of epsilon-greedy on pi^{i-1}"),
            Row("M=1", ("M=1",), SEARCH, "one roll-out per executed step"),
            Row("M=10", ("M=10",), SEARCH, "ten roll-outs per executed step")]


ROWS = {"learning": learning_rows, "planning": planning_rows}


def seeds_of(text: str) -> tuple[int, int]:
    lo, _, hi = text.partition("-")
    first, last = int(lo), int(hi or lo)
    if first < 0 or last < first:
        raise SystemExit(f"--seeds must be FIRST-LAST with 0 <= FIRST <= LAST, got {text!r}")
    return first, last - first + 1


def out_dir(args) -> str:
    return os.path.join(args.out, f"{args.study}-{args.task}-{args.seeds}")


def run_row(args, row: Row) -> None:
    first, n = seeds_of(args.seeds)
    algos = row.algos or study_algos(args.study, args.task)
    algos = [a for a in algos if args.task in algorithms.get(a).tasks]
    cmd = [sys.executable, "-m", "refdop.reproduce", "--tasks", args.task, "--algos",
           *algos, "--seeds", str(n), "--seed", str(first), "--set", "eval_disagreement=true",
           "--out", os.path.join(out_dir(args), row.name), "--quiet"]
    if args.workers:
        cmd += ["--workers", str(args.workers)]
    if args.iterations:
        cmd += ["--iterations", str(args.iterations)]
    for s in row.sets:
        cmd += ["--set", s]
    print(f"[{args.study} {args.task}] {row.name}: {' '.join(cmd[3:])}", flush=True)
    subprocess.run(cmd, check=True, cwd=ROOT)


def _finals(path: str) -> dict[str, dict[int, list[dict]]]:
    """results.jsonl -> {algo: {seed: [metrics by iteration]}}."""
    out: dict[str, dict[int, list[dict]]] = {}
    with open(path, encoding="utf-8") as fh:
        for line in fh:
            r = json.loads(line)
            out.setdefault(r["algo"], {}).setdefault(r["seed"], []).append(r)
    return {a: {s: [r["metrics"] for r in sorted(v, key=lambda r: r["iteration"])]
                for s, v in d.items()} for a, d in out.items()}


def _ms(xs) -> str:
    xs = [x for x in xs if x is not None and not (isinstance(x, float) and math.isnan(x))]
    if not xs:
        return "-"
    m, s = float(np.mean(xs)), float(np.std(xs, ddof=1)) if len(xs) > 1 else 0.0
    return f"{m:.2f} ± {s:.2f}"


def _m(xs, fmt="{:.2f}") -> str:
    xs = [x for x in xs if x is not None]
    return fmt.format(float(np.mean(xs))) if xs else "-"


COLUMNS = ("row", "algorithm", "planner reward", "learning (last - first)", "explored states",
           "sim calls / decision", "gap closed", "differs from one-step", "differs from optimal",
           "Q rank corr. (eval)", "Eq. 2 recall (eval)", "greedy regret (eval)")


def row_lines(name: str, runs: dict[str, dict[int, list[dict]]]) -> list[list[str]]:
    out = []
    for algo in [a for a in algorithms.names() if a in runs]:
        seeds = runs[algo]
        last = [v[-1] for v in seeds.values()]
        learn = [v[-1]["reward"] - v[0]["reward"] for v in seeds.values()]
        out.append([name, algorithms.label(algo), _ms([m["reward"] for m in last]),
                    _ms(learn), _m([m["states_explored"] for m in last], "{:.0f}"),
                    _m([m.get("planner_sim_calls") for m in last], "{:.0f}"),
                    _m([m.get("gap_closed") for m in last], "{:.0%}"),
                    _m([m.get("planner_vs_onestep") for m in last], "{:.0%}"),
                    _m([m.get("planner_vs_optimal") for m in last], "{:.0%}"),
                    _m([m.get("exact_spearman_eval") for m in last]),
                    _m([m.get("exact_recall_eval") for m in last], "{:.0%}"),
                    _m([m.get("exact_regret_eval") for m in last], "{:.3f}")])
    return out


def report(args, rows: list[Row]) -> str:
    lines = [f"# The {args.study} study on {args.task}, seeds {args.seeds}", "",
             "Generated by `python benchmarks/study.py " + " ".join(sys.argv[1:]) + "`. "
             "Mean ± sample std over the seeds at the last iteration; diagnostics against "
             "the exact Q*_gamma on the evaluation's states (nav and fetch only).", "",
             "| " + " | ".join(COLUMNS) + " |", "|" + "---|" * len(COLUMNS)]
    budgets = []
    for row in rows:
        path = os.path.join(out_dir(args), row.name, "results.jsonl")
        if not os.path.exists(path):
            continue
        runs = _finals(path)
        lines += ["| " + " | ".join(c) + " |" for c in row_lines(row.name, runs)]
        for algo, seeds in runs.items():
            curves = [v[-1].get("budget_curve") for v in seeds.values()]
            if all(curves):
                budgets.append((algo, curves))
    ran = [r for r in rows
           if os.path.exists(os.path.join(out_dir(args), r.name, "results.jsonl"))]
    lines += ["", "Rows:", ""] + [f"- `{r.name}` ({', '.join(r.sets) or 'defaults'}): {r.why}"
                                  for r in ran]
    if budgets:
        lines += ["", "## The budget curve (the default row's last iteration)", "",
                  "| algorithm | descents | planner reward | simulator calls / decision | "
                  "explored states / decision |", "|---|---|---|---|---|"]
        for algo, curves in budgets:
            for k, point in enumerate(curves[0]):
                lines.append(f"| {algorithms.label(algo)} | {point['descents']} | "
                             f"{_ms([c[k]['reward'] for c in curves])} | "
                             f"{_m([c[k]['sim_calls_per_decision'] for c in curves], '{:.0f}')}"
                             f" | {_m([c[k]['states_per_decision'] for c in curves], '{:.1f}')} |")
    return "\n".join(lines) + "\n"


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("study", choices=("learning", "planning", "report"))
    p.add_argument("--task", required=True, choices=("nav", "fetch", "handover"))
    p.add_argument("--of", default="learning", choices=tuple(ROWS),
                   help="with 'report': which study")
    p.add_argument("--seeds", default="100-104")
    p.add_argument("--rows", default=None, help="comma-separated row names (default all)")
    p.add_argument("--workers", type=int, default=None)
    p.add_argument("--iterations", type=int, default=None, help="override (smoke tests)")
    p.add_argument("--out", default=os.path.join(ROOT, "study"))
    p.add_argument("--doc", default=None, help="report path (default docs/study-...md)")
    args = p.parse_args()
    if args.study == "report":
        args.study = args.of
    rows = ROWS[args.study](args.task)
    if args.rows:
        want = set(args.rows.split(","))
        rows = [r for r in rows if r.name in want]
    if sys.argv[1] != "report":
        for row in rows:
            run_row(args, row)
    doc = args.doc or os.path.join(ROOT, "docs", f"study-{args.study}-{args.task}.md")
    with open(doc, "w", encoding="utf-8") as fh:
        fh.write(report(args, ROWS[args.study](args.task)))
    print(f"report: {doc}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
