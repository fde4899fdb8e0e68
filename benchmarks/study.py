"""The readings study: every reading of the paper that decides a result, measured.

    python benchmarks/study.py learning --task fetch --seeds 100-104 [--rows a,b] [--workers 2]
    python benchmarks/study.py planning --task nav --seeds 100-104
    python benchmarks/study.py report --task fetch             # tables only, from what ran
    python benchmarks/study.py learning --task nav --set T=2   # --set: for every row, first

Each row is one reading: a set of config overrides (`--set`) and the algorithms it
concerns. A row runs through `python -m refdop.reproduce` into
study/<study>-<task>-<seeds>/<row>/ (resumable, every core), and the report
docs/study-<study>-<task>.md tabulates, per row and algorithm, the final planner reward
(mean, sample std), the learning (last iteration minus first), the explored states, the
share of the gap from the random policy to the optimum that the planner closes, the mean
size of Eq. 2's candidate set in the last iteration's training searches, the
disagreement with one-step lookahead and with the optimal action, and Q against the
exact Q*_gamma (rank correlation, Eq. 2's recall of an optimal action, the greedy
action's regret) on the evaluation's states, where the exact solver exists. The learning
study's report on fetch and handover also checks each DOP row against the targets the
study is for (`target_lines`). The report is a marked block of the doc: whatever the doc
holds outside the markers (a reader's "What it says") survives a new report.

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
import sys
from dataclasses import dataclass

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

from refdop import algorithms  # noqa: E402
from refdop.reproduce.cli import main as reproduce_main  # noqa: E402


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
    # A row that changes the training budget changes the baselines' explored states too.
    budget = ("dop", "vanilla-uct", "qcp")
    rows = [Row("default", (), (), "the defaults; every algorithm of the study")]
    rows += [Row("T=30", ("T=30",), budget, "three times the search calls, so three times "
                 "the transitions per iteration"),
             Row("descents=3", ("descents=3",), budget, "three descents per training search "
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
             *_lambda_to_max(task),
             Row("eps_A=0", ("eps_A=0",), dop, "no random admissible action"),
             Row("eps_A=0.6", ("eps_A=0.6",), dop, "twice the paper's eps_A"),
             Row("eps_mode=offset", ("eps_mode=offset",), dop, "eps_A as Eq. 2's offset"),
             Row("dataset_rollouts", ("dataset_rollouts=true",), dop, "the roll-outs' "
                 "transitions aggregated too")]
    return rows


def _lambda_to_max(task: str) -> list[Row]:
    """lambda rising to lambda_max = 0.95 at the task's last iteration, as the default
    schedule does on nav's tenth: with the exact Q* on fetch, the worst action is within
    15% of the best in 99% of the states, so Eq. 2 prunes nothing below lambda ~0.85."""
    if task == "nav":  # the default schedule already ends at 0.95
        return []
    step = {"fetch": "0.075", "handover": "0.225"}[task]
    return [Row(f"lambda_step={step}", (f"lambda_step={step}",), ("dop", "dop-exact-q"),
                "lambda from 0.5 up to 0.95 at the last iteration: can Eq. 2 prune?")]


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
    cmd = ["--tasks", args.task, "--algos", *algos, "--seeds", str(n), "--seed", str(first),
           "--set", "eval_disagreement=true", "--out", os.path.join(out_dir(args), row.name),
           "--quiet"]
    if args.workers:
        cmd += ["--workers", str(args.workers)]
    if args.iterations:
        cmd += ["--iterations", str(args.iterations)]
    for s in (*args.set, *row.sets):  # the row's own reading comes last, so it wins
        cmd += ["--set", s]
    print(f"[{args.study} {args.task}] {row.name}: python -m refdop.reproduce {' '.join(cmd)}",
          flush=True)
    # in this process: a row is one reproduction, and a process per row would pay the
    # imports and the kernels' loading again
    rc = reproduce_main(cmd)
    if rc:
        raise SystemExit(f"row {row.name}: refdop.reproduce exited with {rc}")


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


COLUMNS = ("row", "algorithm", "seeds", "planner reward", "learning (last - first)",
           "explored states", "dataset", "Eq. 2 candidates", "sim calls / decision", "gap closed",
           "differs from one-step", "differs from optimal", "Q rank corr. (eval)",
           "Eq. 2 recall (eval)", "greedy regret (eval)")


def row_lines(name: str, runs: dict[str, dict[int, list[dict]]]) -> list[list[str]]:
    out = []
    for algo in [a for a in algorithms.names() if a in runs]:
        seeds = runs[algo]
        last = [v[-1] for v in seeds.values()]
        learn = [v[-1]["reward"] - v[0]["reward"] for v in seeds.values()]
        out.append([name, algorithms.label(algo), str(len(seeds)),
                    _ms([m["reward"] for m in last]), _ms(learn),
                    _m([m["states_explored"] for m in last], "{:.0f}"),
                    _m([m.get("dataset") for m in last], "{:.0f}"),
                    _m([m.get("candidates_mean") for m in last], "{:.1f}"),
                    _m([m.get("planner_sim_calls") for m in last], "{:.0f}"),
                    _m([m.get("gap_closed") for m in last], "{:.0%}"),
                    _m([m.get("planner_vs_onestep") for m in last], "{:.0%}"),
                    _m([m.get("planner_vs_optimal") for m in last], "{:.0%}"),
                    _m([m.get("exact_spearman_eval") for m in last]),
                    _m([m.get("exact_recall_eval") for m in last], "{:.0%}"),
                    _m([m.get("exact_regret_eval") for m in last], "{:.3f}")])
    return out


def _stats(xs) -> tuple[float, float]:
    xs = np.asarray(xs, float)
    return float(xs.mean()), float(xs.std(ddof=1)) if len(xs) > 1 else 0.0


def _pooled(s1: float, s2: float) -> float:
    return math.sqrt((s1 * s1 + s2 * s2) / 2)


def _final(runs, algo: str, key: str = "reward", at: int = -1) -> list[float]:
    return [v[at][key] for v in runs[algo].values()]


TARGETS = {
    "fetch": ("On fetch: DOP's planner within the pooled std of vanilla-UCT's reward, with "
              "at most 60% of its explored states, and learning that shows (the last "
              "iteration's mean above the first's by more than their pooled std).",
              ["vanilla-UCT", "gap (pooled std)", "explored / vanilla-UCT's"]),
    "handover": ("On handover: learning that shows (as on fetch), and DOP's planner at "
                 "least Q-CP's.", ["Q-CP", "DOP - Q-CP"]),
}


def _against(task: str, runs, ref, dop: str) -> tuple[list[str], bool]:
    """The target's comparison cells of `dop` against the baseline runs `ref`."""
    m, s = _stats(_final(runs, dop))
    base = "vanilla-uct" if task == "fetch" else "qcp"
    if base not in ref:
        return ["-"] * len(TARGETS[task][1]), False
    mb, sb = _stats(_final(ref, base))
    if task == "handover":
        return [f"{mb:.2f} ± {sb:.2f}", f"{m - mb:+.2f}"], m >= mb
    share = np.mean(_final(runs, dop, "states_explored")) / np.mean(
        _final(ref, base, "states_explored"))
    gap, pooled = mb - m, _pooled(s, sb)
    return ([f"{mb:.2f} ± {sb:.2f}", f"{gap:+.2f} ({pooled:.2f})", f"{share:.0%}"],
            gap <= pooled and share <= 0.6)


def verdict(algo: str, met: bool) -> str:
    # DOP with the exact Q learns nothing: it separates learning from planning.
    if algo == "dop-exact-q":
        return "(diagnostic)"
    return "**met**" if met else "not met"


def target_lines(task: str, results: dict[str, dict], rows: list[Row]) -> list[str]:
    """The learning study's targets on fetch and handover, one line per DOP row (and DOP
    with the exact Q); a row's baselines are its own where it runs them (a row that
    changes the training budget), else the default row's."""
    if task not in TARGETS:
        return []
    own = {r.name: not r.algos or "vanilla-uct" in r.algos for r in rows}
    text, cols = TARGETS[task]
    head = ["row", "algorithm", "planner reward", "learning (pooled std)", *cols, "target"]
    lines = ["", "## The targets", "", text + " Baselines from the row itself where it ran "
             "them, else from the default row.", "", "| " + " | ".join(head) + " |",
             "|" + "---|" * len(head)]
    for name, runs in results.items():
        ref = runs if own[name] else results.get("default", {})
        for dop in [a for a in ("dop", "dop-exact-q") if a in runs]:
            (m, s), (mf, sf) = _stats(_final(runs, dop)), _stats(_final(runs, dop, at=0))
            learns = m - mf > _pooled(s, sf)
            cells, ok = _against(task, runs, ref, dop)
            lines.append("| " + " | ".join([
                name, algorithms.label(dop), f"{m:.2f} ± {s:.2f}",
                f"{m - mf:+.2f} ({_pooled(s, sf):.2f})", *cells,
                verdict(dop, ok and learns)]) + " |")
    return lines


def _budget_lines(budgets) -> list[str]:
    if not budgets:
        return []
    lines = ["", "## The budget curve (the default row's last iteration)", "",
             "| algorithm | descents | planner reward | simulator calls / decision | "
             "explored states / decision |", "|---|---|---|---|---|"]
    for algo, curves in budgets:
        for k, point in enumerate(curves[0]):
            lines.append(f"| {algorithms.label(algo)} | {point['descents']} | "
                         f"{_ms([c[k]['reward'] for c in curves])} | "
                         f"{_m([c[k]['sim_calls_per_decision'] for c in curves], '{:.0f}')}"
                         f" | {_m([c[k]['states_per_decision'] for c in curves], '{:.1f}')} |")
    return lines


def report(args, rows: list[Row], argv: list[str]) -> str:
    """The generated block: the table of every row that ran, what did not, the targets
    (learning study) and the budget curve (planning study)."""
    lines = [f"Generated by `python benchmarks/study.py {' '.join(argv)}`: seeds {args.seeds}. "
             "Mean ± sample std over the seeds at the last iteration; diagnostics against "
             "the exact Q*_gamma on the evaluation's states (nav and fetch only).", "",
             "| " + " | ".join(COLUMNS) + " |", "|" + "---|" * len(COLUMNS)]
    results, budgets = {}, []
    for row in rows:
        path = os.path.join(out_dir(args), row.name, "results.jsonl")
        if os.path.exists(path):
            results[row.name] = _finals(path)
    for name, runs in results.items():
        lines += ["| " + " | ".join(c) + " |" for c in row_lines(name, runs)]
        for algo, seeds in runs.items():
            curves = [v[-1].get("budget_curve") for v in seeds.values()]
            if all(curves):
                budgets.append((algo, curves))
    lines += ["", "Rows:", ""] + [f"- `{r.name}` ({', '.join(r.sets) or 'defaults'}): {r.why}"
                                  for r in rows if r.name in results]
    missing = [r.name for r in rows if r.name not in results]
    if missing:
        lines += ["", f"Not run (no results under {out_dir(args)}): "
                  + ", ".join(f"`{n}`" for n in missing) + "."]
    if args.study == "learning":
        lines += target_lines(args.task, results, rows)
    return "\n".join(lines + _budget_lines(budgets)) + "\n"


BEGIN = "<!-- refdop:study:begin"
END = "<!-- refdop:study:end -->"


def write_doc(path: str, title: str, block: str) -> None:
    """Write the report as the doc's marked block. What the doc holds outside the markers
    (the prose a reader wrote from the numbers) is kept; a doc without them is replaced."""
    marked = (f"{BEGIN} (generated: python benchmarks/study.py report; do not edit) -->\n"
              f"{block}{END}\n")
    old = open(path, encoding="utf-8").read() if os.path.exists(path) else ""
    if BEGIN in old and END in old:
        head, rest = old.split(BEGIN, 1)
        text = head + marked + rest.split(END, 1)[1].lstrip("\n")
    else:
        text = f"{title}\n\n{marked}"
    with open(path, "w", encoding="utf-8") as fh:
        fh.write(text)


def parse(argv: list[str] | None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("study", choices=("learning", "planning", "report"))
    p.add_argument("--task", required=True, choices=("nav", "fetch", "handover"))
    p.add_argument("--of", default="learning", choices=tuple(ROWS),
                   help="with 'report': which study")
    p.add_argument("--seeds", default="100-104")
    p.add_argument("--rows", default=None, help="comma-separated row names (default all)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="a config override for every row, before the row's own (repeatable)")
    p.add_argument("--workers", type=int, default=None)
    p.add_argument("--iterations", type=int, default=None, help="override (smoke tests)")
    p.add_argument("--out", default=os.path.join(ROOT, "study"))
    p.add_argument("--doc", default=None, help="report path (default docs/study-...md)")
    return p, p.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    p, args = parse(argv)
    runs = args.study != "report"
    args.study = args.study if runs else args.of
    rows = ROWS[args.study](args.task)
    if args.rows:
        want = args.rows.split(",")
        unknown = sorted(set(want) - {r.name for r in rows})
        if unknown:
            p.error(f"unknown rows {unknown}; the {args.study} rows on {args.task}: "
                    + ", ".join(r.name for r in rows))
        rows = [r for r in rows if r.name in want]
    if runs:
        for row in rows:
            run_row(args, row)
    doc = args.doc or os.path.join(ROOT, "docs", f"study-{args.study}-{args.task}.md")
    write_doc(doc, f"# The {args.study} study on {args.task}",
              report(args, ROWS[args.study](args.task), argv))
    print(f"report: {doc}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
