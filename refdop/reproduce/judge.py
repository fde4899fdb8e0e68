"""Judging the claims: each part's per-seed statistic and paired tests, Holm's correction
over every part judged together, and each claim's verdict (the rules: claims.py).

    judge_all({task: {algo: Series}}) -> Judgement
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass, replace

import numpy as np

from refdop import algorithms
from refdop.reproduce import paired
from refdop.reproduce.claims import ALPHA, CLAIMS, FIRST, Claim, Part, parts_of
from refdop.reproduce.stats import Series, pair

STATUSES = ("holds", "contradicted", "not shown", "untestable", "no data")


@dataclass(frozen=True)
class PartResult:
    """One part judged. vs: the comparator whose numbers `effect` shows (for a part
    against every other algorithm, the one that comes closest to breaking it).
    p_holds, p_contra: one-sided p-values (t-test); p = min(1, 2 min(both)); p_holm: p
    adjusted over the family; p_wilcoxon: `p` by the exact signed-rank test instead."""

    claim: str
    part: Part
    vs: str
    n: int
    effect: paired.Effect | None
    p_holds: float = math.nan
    p_contra: float = math.nan
    p: float = math.nan
    p_wilcoxon: float = math.nan
    p_holm: float = math.nan
    status: str = "no data"
    missing: tuple[str, ...] = ()

    @property
    def testable(self) -> bool:
        return self.part.test != "none"


@dataclass(frozen=True)
class ClaimResult:
    claim: Claim
    parts: tuple[PartResult, ...]
    verdict: str
    why: str


@dataclass(frozen=True)
class Judgement:
    """Every claim's result; `family` is the number of parts Holm's correction ran over."""

    claims: tuple[ClaimResult, ...]
    family: int
    seeds: tuple[int, ...]

    def __iter__(self) -> Iterator[ClaimResult]:
        return iter(self.claims)

    def __len__(self) -> int:
        return len(self.claims)

    def counts(self) -> dict[str, int]:
        from refdop.reproduce.claims import VERDICTS

        return {v: sum(c.verdict == v for c in self.claims) for v in VERDICTS}


# --- one part ---------------------------------------------------------------------------
def per_seed(part: Part, a: Series, b: Series | None) -> dict[int, float]:
    """{seed: x_s}, the part's statistic for each seed both runs have (finite only)."""
    if part.measure == "gain":
        seeds, last, first = pair(a.at(part.col, "last"), a.at(part.col, "initial"))
        x = last - first
    elif part.measure == "over-floor":
        seeds, va, floor = pair(a.at(part.col, part.when, FIRST), a.at("floor", part.when,
                                                                        FIRST))
        x = va - floor
    else:
        seeds, va, vb = pair(a.at(part.col, part.when, FIRST), b.at(part.col, part.when,
                                                                    FIRST))
        with np.errstate(divide="ignore", invalid="ignore"):
            x = {"diff": va - vb, "log-ratio": np.log(va / vb), "saving": 1 - va / vb,
                 "excess": va / vb - 1}[part.measure]
    return {s: float(v) for s, v in zip(seeds, x, strict=True) if math.isfinite(v)}


def pvalues(part: Part, x, test=paired.t_test) -> tuple[float, float]:
    """(p that the part holds, p that the data contradict it), one-sided each."""
    if part.test == "greater":
        return test(x, part.lo, "greater"), test(x, part.lo, "less")
    if part.test == "less":
        return test(x, part.hi, "less"), test(x, part.hi, "greater")
    return paired.tost(x, part.lo, part.hi, test), paired.outside(x, part.lo, part.hi, test)


def _both(p_holds: float, p_contra: float) -> float:
    return min(1.0, 2.0 * min(p_holds, p_contra))


def measure(key: str, part: Part, runs: dict[str, Series]) -> PartResult:
    """The part's tests on `runs`, before the family's correction (status 'not shown'),
    or 'untestable' / 'no data'."""
    if part.test == "none":
        return PartResult(key, part, "", 0, None, status="untestable")
    others = [part.b] if isinstance(part.b, str) else list(part.b)
    missing = tuple(x for x in [part.a, *others] if x and x not in runs)
    if missing:
        return PartResult(key, part, "", 0, None, missing=missing)
    rows = []
    for o in others:
        x = np.array(list(per_seed(part, runs[part.a], runs.get(o)).values()))
        if len(x) < 2:
            return PartResult(key, part, o, len(x), None)
        rows.append((o, x, *pvalues(part, x), *pvalues(part, x, paired.wilcoxon)))
    # Against several algorithms at once (an intersection-union test), the part holds only
    # if it holds against each: p_holds is the largest; it is contradicted if it fails
    # against any: the smallest p_contra, Bonferroni-corrected.
    weakest = max(rows, key=lambda r: r[2])
    k = len(rows)
    p_h, p_c = weakest[2], min(1.0, k * min(r[3] for r in rows))
    w_h, w_c = max(r[4] for r in rows), min(1.0, k * min(r[5] for r in rows))
    x = weakest[1]
    return PartResult(key, part, weakest[0], len(x), paired.effect(x, part.center), p_h, p_c,
                      _both(p_h, p_c), _both(w_h, w_c), status="not shown")


# --- the family and the verdicts -----------------------------------------------------------
def correct(results: list[PartResult]) -> list[PartResult]:
    """Holm over the parts that were tested; each gets its adjusted p and its status."""
    tested = [i for i, r in enumerate(results) if r.status == "not shown"]
    adjusted = paired.holm([results[i].p for i in tested]) if tested else []
    out = list(results)
    for i, adj in zip(tested, adjusted, strict=True):
        r = results[i]
        status = "not shown"
        if adj <= ALPHA:
            status = "holds" if r.p_holds <= r.p_contra else "contradicted"
        out[i] = replace(r, p_holm=float(adj), status=status)
    return out


def verdict(claim: Claim, parts: list[PartResult]) -> tuple[str, str]:
    """(verdict, why) of one claim from its judged parts (rules: claims.py)."""
    if claim.untestable:
        return "untestable here", claim.untestable[0].upper() + claim.untestable[1:] + "."
    tested = [r for r in parts if r.testable]
    if not tested:
        return "untestable here", "; ".join(r.part.untestable for r in parts) + "."
    notes = [f"{r.part.text()}: untestable, {r.part.untestable}" for r in parts
             if not r.testable]
    nodata = [r for r in tested if r.status == "no data"]
    if nodata:
        gone = sorted({m for r in nodata for m in r.missing})
        why = (", ".join(algorithms.label(m) for m in gone) + " did not run" if gone
               else "fewer than 2 seeds ran")
        return "not tested", why[0].upper() + why[1:] + "."
    why = "; ".join([describe(r) for r in tested] + notes) + "."
    contradicted = [r for r in tested if r.status == "contradicted"]
    short = [r for r in tested if r.part.core and r.status != "holds"]
    if contradicted:
        return "not reproduced", f"Contradicted: {tag(contradicted[0])}. " + why
    if short:
        return "not reproduced", f"A core part is not shown: {tag(short[0])}. " + why
    if all(r.status == "holds" for r in tested):
        return "reproduced", "Every part holds. " + why
    return "partly", "The core parts hold, not every other part. " + why


def judge_all(runs_by_task: dict[str, dict[str, Series]],
              claims: tuple[Claim, ...] = CLAIMS) -> Judgement:
    """Every claim (of `claims`) of the tasks in `runs_by_task`, its parts corrected
    together."""
    chosen = [c for c in claims if c.task in runs_by_task]
    flat = [(c, measure(c.key, p, runs_by_task[c.task])) for c in chosen for p in parts_of(c)]
    judged = correct([r for _, r in flat])
    by_claim: dict[str, list[PartResult]] = {c.key: [] for c in chosen}
    for r in judged:
        by_claim[r.claim].append(r)
    out = tuple(ClaimResult(c, tuple(by_claim[c.key]), *verdict(c, by_claim[c.key]))
                for c in chosen)
    seeds = sorted({s for runs in runs_by_task.values() for s_ in runs.values()
                    for s in s_.seeds})
    return Judgement(out, sum(r.status != "untestable" and r.status != "no data"
                              for r in judged), tuple(seeds))


# --- words -------------------------------------------------------------------------------
def quantity(r: PartResult) -> str:
    """What the statistic is, in words: 'DOP − vanilla-UCT', 'states DOP / vanilla-UCT'."""
    a, b, m = algorithms.label(r.part.a), algorithms.label(r.vs), r.part.measure
    col = {"reward": "reward", "policy": "policy reward", "success": "success",
           "states": "states", "samples": "samples"}.get(r.part.col, r.part.col)
    when = f", iterations 1-{FIRST}" if r.part.when == "first" else ""
    return {"diff": f"{col} {a} − {b}{when}", "log-ratio": f"{col} {a} / {b}{when}",
            "saving": f"1 − {col} {a} / {b}", "excess": f"{col} {a} / {b} − 1",
            "gain": f"{col} {a}, last − first iteration",
            "over-floor": f"{col} {a} − random policy"}[m]


def estimate(r: PartResult) -> str:
    """The mean of the statistic with its 95% CI, in the statistic's own units."""
    e = r.effect
    if e is None:
        return "–"
    m = r.part.measure
    if m == "log-ratio":
        return f"×{math.exp(e.mean):.2f} [{math.exp(e.low):.2f}, {math.exp(e.high):.2f}]"
    if m in ("saving", "excess"):
        return f"{e.mean:.0%} [{e.low:.0%}, {e.high:.0%}]"
    if r.part.col == "success":
        return f"{100 * e.mean:+.0f} [{100 * e.low:+.0f}, {100 * e.high:+.0f}] points"
    return f"{e.mean:+.2f} [{e.low:+.2f}, {e.high:+.2f}]"


def describe(r: PartResult) -> str:
    """One clause: the assertion, its status, the number that decides it."""
    return f"{r.part.text()}: {r.status} ({quantity(r)} = {estimate(r)})"


def tag(r: PartResult) -> str:
    """The part in a few symbols: 'reward DOP ≈ vanilla-UCT', 'states Q-CP 0-25% fewer
    than DOP', 'reward DQN < DOP, it. 1-3'."""
    p = r.part
    a = algorithms.label(p.a)
    if isinstance(p.b, tuple):
        b = "every other"
    else:
        b = algorithms.label(p.b)
    early = f", it. 1-{FIRST}" if p.when == "first" else ""
    if p.measure == "gain":
        return f"{'reward' if p.col == 'reward' else 'policy'} {a}: last > first"
    if p.measure == "over-floor":
        return f"policy {a} > random policy"
    if p.test == "within":
        if p.measure == "diff":
            return f"{p.col} {a} ≈ {b}"
        if p.measure == "log-ratio":
            return f"{p.col} {a} ≈ {b} (×{math.exp(p.hi):.2g})"
        word = "fewer" if p.measure == "saving" else "more"
        span = (f"{p.lo:.0%}-{p.hi:.0%}" if p.lo == 0 else f"~{p.center:.0%}")
        return f"{p.col} {a} {span} {word} than {b}"
    sign = ">" if p.test == "greater" else "<"
    return f"{p.col} {a} {sign} {b}{early}"


def hypothesis(r: PartResult) -> str:
    """H1 on the mean of the per-seed statistic, in words and numbers."""
    p, q = r.part, quantity(r)
    if isinstance(p.b, tuple):
        q += " (each of " + ", ".join(algorithms.label(b) for b in p.b) + ")"
    pct = p.measure in ("saving", "excess")

    def v(x: float) -> str:
        if p.measure == "log-ratio":
            return f"{math.exp(x):.3g}"
        return f"{x:.0%}" if pct else f"{x:g}"

    if p.test == "within":
        return f"{v(p.lo)} < {q} < {v(p.hi)}"
    if p.measure == "log-ratio":
        return f"{q} {'>' if p.test == 'greater' else '<'} 1"
    return f"{q} {'>' if p.test == 'greater' else '<'} {v(p.center)}"
