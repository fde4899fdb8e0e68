"""Generated Markdown: the claims, the deviations, the seeds, numbers from the results;
and the marked blocks that carry it into README.md, PAPER_NOTES.md, REPRODUCTION.md and
docs/reproduce.md, so that every document says what one judgement says.

A block is whatever lies between its two markers (inline, or on lines of its own):

    <!-- refdop:NAME:begin (generated: python -m refdop.reproduce.docs; do not edit) -->
    <!-- refdop:NAME:end -->

NAME (`render`):
    claims               the verdicts, one row per claim, with the parts that decide them
    claims-full          REPRODUCTION.md's section: the rules, the paper's full words, every
                         part's test, effect size and p-values
    claims-count         the verdicts counted, one line
    deviations           refdop.reproduce.deviations as a table
    seeds                which seeds chose what (reproduction/choices.json)
    numbers:final-TASK   TASK's last iteration, every algorithm (mean ± std over seeds),
                         with the random policy, the optimum and the gap closed
    numbers:budget-TASK  TASK's budget curves read at equal simulator calls per decision
    numbers:learning     DOP's planner and greedy policy, iteration 1 -> the last, per task
    numbers:states-counted   nav's explored (tree) and generated (all) states, last iteration
"""

from __future__ import annotations

import json
import math
import os
import re
from dataclasses import dataclass

from refdop import algorithms
from refdop import config as cfg
from refdop.errors import RefdopError
from refdop.reproduce import claims, judge
from refdop.reproduce.deviations import DEVIATIONS
from refdop.reproduce.grid import DEFAULT_SEEDS
from refdop.reproduce.stats import Series

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
CHOICES = os.path.join(ROOT, "reproduction", "choices.json")
TUNING_SEEDS, TEST_SEEDS = 100, 200  # the first held-out seed of each use
NA = "–"
BEGIN = "<!-- refdop:{}:begin (generated: python -m refdop.reproduce.docs; do not edit) -->"
END = "<!-- refdop:{}:end -->"
MARKED = re.compile(r"<!-- refdop:([a-z0-9-]+(?::[a-z0-9-]+)?):begin[^>]*-->(.*?)"
                    r"<!-- refdop:\1:end -->", re.S)


@dataclass(frozen=True)
class Context:
    """What every block is made from: the runs, their judgement, the choices file."""

    runs: dict[str, dict[str, Series]]
    judgement: judge.Judgement
    choices: tuple[dict, ...]
    choices_path: str


def read_choices(path: str = CHOICES) -> tuple[dict, ...]:
    """The rows of reproduction/choices.json ({key, value, chosen_on_seeds, evidence});
    () when there is no such file, one error line when it is malformed."""
    if not os.path.exists(path):
        return ()
    try:
        with open(path, encoding="utf-8") as fh:
            rows = json.load(fh)["choices"]
        for r in rows:
            if not {"key", "value", "chosen_on_seeds", "evidence"} <= set(r):
                raise KeyError("key, value, chosen_on_seeds, evidence")
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise RefdopError(f"{path}: not a choices file ({type(exc).__name__}: {exc}); each "
                          "row needs key, value, chosen_on_seeds, evidence") from None
    return tuple(rows)


def context(runs: dict[str, dict[str, Series]], choices_path: str = CHOICES) -> Context:
    return Context(runs, judge.judge_all(runs), read_choices(choices_path), choices_path)


def _cell(text: str) -> str:
    return str(text).replace("|", "\\|").replace("\n", " ")


def table(header: list[str], rows: list[list[str]]) -> list[str]:
    out = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    return out + ["| " + " | ".join(_cell(c) for c in r) + " |" for r in rows]


def _p(p: float) -> str:
    if not math.isfinite(p):
        return NA
    return "0" if p == 0 else f"{p:.2g}" if p < 0.01 else f"{p:.2f}"


def _seeds(seeds) -> str:
    seeds = sorted(seeds)
    if seeds and seeds == list(range(seeds[0], seeds[-1] + 1)) and len(seeds) > 2:
        return f"{seeds[0]}-{seeds[-1]}"
    return ", ".join(map(str, seeds)) if seeds else "none"


# --- the claims ------------------------------------------------------------------------------
def rules(ctx: Context) -> str:
    j = ctx.judgement
    return (f"Judged on {len(j.seeds)} seed(s) ({_seeds(j.seeds)}) by the rules of "
            "`refdop/reproduce/claims.py`: every part of a claim is a paired t-test over seeds "
            f"(the same evaluation episodes per seed), with Holm's correction over all {j.family} "
            f"parts tested at alpha = {claims.ALPHA:g}; *comparable* rewards differ by less than "
            f"±{claims.COMPARABLE:g} (one step's reward of the 20-step evaluation), *about x%* "
            f"is x ± {claims.ABOUT * 100:.0f} points, a *similar* number is within a factor "
            f"{1 + claims.SIMILAR:g}, *slightly fewer* is 0-{claims.SLIGHTLY:.0%} fewer, and "
            f"*early* is iterations 1-{claims.FIRST}. A claim is reproduced when every part "
            "holds, not reproduced when a part is contradicted or a core part does not hold, "
            "partly when only a part that is not core is not shown.")


def claims_count(ctx: Context) -> list[str]:
    n = ctx.judgement.counts()
    return [f"**Claims: {n['reproduced']} reproduced, {n['partly']} partly, "
            f"{n['not reproduced']} not reproduced, {n['untestable here']} untestable here, "
            f"{n['not tested']} not tested** (of {len(ctx.judgement)}; "
            f"{ctx.judgement.family} parts tested together).", ""]


def _clause(r: judge.PartResult) -> str:
    if not r.testable:
        return f"{r.part.name}: untestable ({r.part.untestable})"
    core = "" if r.part.core else " (not core)"
    return f"{judge.tag(r)}{core}: **{r.status}** ({judge.estimate(r)})"


def _note(claim: claims.Claim) -> str:
    return f". *Why, as far as we know: {claim.note}.*" if claim.note else ""


def claims_compact(ctx: Context) -> list[str]:
    rows = [[c.claim.task, c.claim.short, f"**{c.verdict}**",
             ("; ".join(_clause(r) for r in c.parts) or c.why) + _note(c.claim)]
            for c in ctx.judgement]
    return ([rules(ctx) + " Every part's test and p-values: REPRODUCTION.md.", ""]
            + table(["task", "claim", "verdict", "the parts: status (mean [95% CI] over "
                     "seeds)"], rows) + [""])


def claims_full(ctx: Context) -> list[str]:
    j = ctx.judgement
    lines = ["## The paper's claims", "", rules(ctx), "",
             "Each claim is the paper's full sentence(s), verbatim. Core parts are those the "
             "claim stands or falls with. p is min(1, 2 min(p that the part holds, p that the "
             "data contradict it)), one-sided t-tests; p Holm is p adjusted over the family; "
             "Wilcoxon p is p by the exact signed-rank test (not used for the verdict: with "
             "10 seeds it cannot pass Holm's first threshold). d_z is the mean's distance from "
             "the claimed value in sample stds of the per-seed statistic.", ""]
    rows = [[c.claim.key, c.claim.where, "“" + claims.detex(c.claim.words) + "”",
             f"**{c.verdict}**", c.why + _note(c.claim)[1:]] for c in j]
    lines += table(["claim", "where", "the paper", "verdict", "why"], rows) + [""]
    part_rows = []
    for c in j:
        for r in c.parts:
            if not r.testable:
                part_rows.append([c.claim.key, r.part.name, "", "untestable: "
                                  + r.part.untestable, "", "", "", "", "", "", "untestable"])
                continue
            e = r.effect
            part_rows.append([c.claim.key, judge.tag(r), "yes" if r.part.core else "no",
                              judge.hypothesis(r), str(r.n), judge.estimate(r),
                              f"{e.d_z:.2f}" if e is not None else NA, _p(r.p),
                              _p(r.p_holm), _p(r.p_wilcoxon), f"**{r.status}**"])
    lines += ["### The parts", ""]
    lines += table(["claim", "part", "core", "H1 (per-seed statistic)", "n", "mean [95% CI]",
                    "d_z", "p", "p Holm", "Wilcoxon p", "status"], part_rows) + [""]
    return lines


# --- deviations, seeds, numbers ------------------------------------------------------------
def deviations(ctx: Context | None = None) -> list[str]:
    keys = set(cfg.field_names())
    rows = [[", ".join(f"`{k}`" if k in keys else k for k in d.key.split(", ")), d.paper,
             d.refdop, d.why, d.where] for d in DEVIATIONS()]
    return (["Where refdop departs from the paper, or fills a silence in a way that moves the "
             "numbers (`refdop/reproduce/deviations.py`). Every other value of the presets is "
             "the paper's where the paper gives one.", ""]
            + table(["key", "the paper", "refdop", "why", "where measured"], rows) + [""])


def seeds(ctx: Context) -> list[str]:
    reported = set(ctx.judgement.seeds)
    rel = os.path.relpath(ctx.choices_path, ROOT)
    lines = [f"Seeds: these results are of seeds {_seeds(reported)}. The reported results "
             f"use seeds 0-{DEFAULT_SEEDS - 1}, the paper's {DEFAULT_SEEDS} runs; defaults "
             f"the paper leaves open are chosen on held-out seeds {TUNING_SEEDS} and up; the "
             "tests and the held-out check of these verdicts "
             "(`benchmarks/bench_claims_heldout.py`) use "
             f"seeds {TEST_SEEDS} and up. Each measured choice and the seeds it was made on "
             f"(`{rel}`); a choice made on a seed of these results is marked: it is to be "
             "made again on held-out seeds.", ""]
    if not ctx.choices:
        return lines + [f"(`{rel}` is missing: no choice is documented.)", ""]
    rows, redo = [], []
    for c in ctx.choices:
        on = c["chosen_on_seeds"]
        flag = ("not recorded" if on is None else "argued, not measured" if not on
                else "**these seeds: redo**" if reported & set(on) else "held-out")
        if on and reported & set(on):
            redo.append(c["key"])
        rows.append([", ".join(f"`{k}`" for k in c["key"].split(", ")), c["value"],
                     NA if on is None else _seeds(on) if on else "none", c["evidence"], flag])
    lines += table(["key", "value", "chosen on seeds", "evidence", ""], rows) + [""]
    lines += [f"Chosen on these seeds: {', '.join(redo) if redo else 'none'}.", ""]
    return lines


def _pm(s: Series, col: str, digits: int = 2) -> str:
    m, sd = s.final(col)
    return NA if not math.isfinite(m) else f"{m:.{digits}f} ± {sd:.{digits}f}"


def final(ctx: Context, task: str) -> list[str]:
    runs = ctx.runs.get(task, {})
    if not runs:
        return [f"(no {task} run in the results)", ""]
    rows = [[algorithms.label(a), _pm(s, "reward"), _pm(s, "policy"), _pm(s, "states", 0),
             _pm(s, "planner_states", 0), _pm(s, "planner_sim_calls", 0),
             _share(s.final("gap_closed")[0])] for a, s in runs.items()]
    for name, col in (("random policy", "floor"), ("optimum (exact)", "optimum")):
        values = [float(s.final(col)[0]) for s in runs.values()]
        values = [v for v in values if math.isfinite(v)]
        if values:
            rows.append([name, f"{sum(values) / len(values):.2f}", "", "", "", "", ""])
    n = max(s.n for s in runs.values())
    return ([f"{task}, last iteration, mean ± std over {n} seed(s) (REPRODUCTION.md):", ""]
            + table(["", "planner reward", "greedy policy", "explored states",
                     "states per decision", "sim calls per decision",
                     "gap closed (random -> optimum)"], rows) + [""])


def _share(v: float) -> str:
    return f"{v:.0%}" if math.isfinite(v) else NA


def budget(ctx: Context, task: str) -> list[str]:
    from refdop.reproduce import ground

    lines = ground.equal_calls(ctx.runs.get(task, {}))
    return lines + [""] if lines else [f"(no {task} budget curve in the results)", ""]


def learning(ctx: Context) -> list[str]:
    parts = []
    for task, runs in ctx.runs.items():
        s = runs.get("dop")
        if s is None:
            continue
        r, p = s.mean("reward"), s.mean("policy")
        parts.append(f"{task}: planner {r[0]:.2f} -> {r[-1]:.2f}, greedy policy {p[0]:.2f} -> "
                     f"{p[-1]:.2f} (iteration 1 -> {s.iterations})")
    return ["; ".join(parts) + "." if parts else "(DOP did not run)"]


def states_counted(ctx: Context) -> list[str]:
    runs = ctx.runs.get("nav", {})
    have = [(a, s) for a, s in runs.items() if math.isfinite(s.final("generated")[0])]
    if not have:
        return ["(no nav run with both counts in the results)"]
    n = max(s.n for _, s in have)
    exp = ", ".join(f"{s.final('states')[0]:.0f} ({algorithms.label(a)})" for a, s in have)
    gen = ", ".join(f"{s.final('generated')[0]:.0f}" for _, s in have)
    return [f"Measured on nav, {n} seeds, last iteration: explored {exp}; generated {gen}."]


def render(name: str, ctx: Context) -> list[str]:
    """The lines of block `name`; one error line naming the known blocks otherwise."""
    fixed = {"claims": claims_compact, "claims-full": claims_full,
             "claims-count": claims_count, "deviations": deviations, "seeds": seeds,
             "numbers:learning": learning, "numbers:states-counted": states_counted}
    if name in fixed:
        return fixed[name](ctx)
    kind, _, task = name.partition("-")
    per_task = {"numbers:final": final, "numbers:budget": budget}
    if kind in per_task and task in algorithms.TASKS:
        return per_task[kind](ctx, task)
    known = sorted(fixed) + [f"{k}-{t}" for k in per_task for t in algorithms.TASKS]
    raise RefdopError(f"unknown generated block {name!r}; known blocks: {', '.join(known)}")


# --- the markers -----------------------------------------------------------------------------
def wrap(name: str, lines: list[str]) -> list[str]:
    """`lines` between the markers of block `name`, each marker on a line of its own (a
    table keeps its blank line before the end marker: Markdown ends it there)."""
    return [BEGIN.format(name), *lines, END.format(name)]


def names_in(text: str) -> list[str]:
    return [m.group(1) for m in MARKED.finditer(text)]


def fill(text: str, ctx: Context) -> str:
    """`text` with every block regenerated; a block on lines of its own stays so, an inline
    one stays inline (its lines joined by spaces)."""
    def one(m: re.Match) -> str:
        name, old = m.group(1), m.group(2)
        lines = render(name, ctx)
        if "\n" in old:
            return "\n".join(wrap(name, lines))
        return BEGIN.format(name) + " ".join(x for x in lines if x) + END.format(name)

    return MARKED.sub(one, text)
