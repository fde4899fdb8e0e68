"""Do the verdicts hold on held-out seeds? The paper's grid again, on seeds 200-209.

    python benchmarks/bench_claims_heldout.py                # every task, 10 seeds (long)
    python benchmarks/bench_claims_heldout.py --quick        # nav, 2 seeds, 1 iteration
    python benchmarks/bench_claims_heldout.py --out DIR --workers N --tasks nav fetch

It runs `python -m refdop.reproduce --seed 200 --seeds N --out DIR` (resumable: run it
again to continue), judges the held-out results by the same rules (refdop.reproduce
.claims), and prints each claim's verdict on the reported seeds (the committed
reproduction/results.jsonl) beside its verdict on the held-out seeds. A verdict that
changes is a verdict the reported seeds alone do not support. Too slow for a test.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
REPORTED = os.path.join(ROOT, "reproduction", "results.jsonl")
FIRST_HELDOUT = 200


def run_grid(out: str, seeds: int, tasks: list[str] | None, iterations: int | None,
             workers: int | None) -> float:
    """Run (or resume) the grid on the held-out seeds; its wall time in seconds."""
    cmd = [sys.executable, "-m", "refdop.reproduce", "--seed", str(FIRST_HELDOUT), "--seeds",
           str(seeds), "--out", out, "--quiet"]
    cmd += ["--tasks", *tasks] if tasks else []
    cmd += ["--iterations", str(iterations)] if iterations else []
    cmd += ["--workers", str(workers)] if workers else []
    print("$ " + " ".join(cmd[1:]), flush=True)
    t0 = time.perf_counter()
    rc = subprocess.call(cmd, cwd=ROOT)
    if rc != 0:
        raise SystemExit(f"the held-out sweep failed (exit code {rc}); see above")
    return time.perf_counter() - t0


def judged(path: str, tasks: list[str] | None):
    from refdop.reproduce import judge
    from refdop.reproduce.stats import load_runs

    runs = load_runs(path)
    return judge.judge_all({t: r for t, r in runs.items() if not tasks or t in tasks})


def compare(reported, heldout) -> list[list[str]]:
    """One row per claim: key, verdict on the reported seeds, on the held-out seeds, and
    per part the two statuses where they differ."""
    old = {c.claim.key: c for c in reported} if reported is not None else {}
    rows = []
    for c in heldout:
        o = old.get(c.claim.key)
        was = o.verdict if o else "–"
        moved = []
        if o:
            for a, b in zip(o.parts, c.parts, strict=True):
                if a.testable and a.status != b.status:
                    moved.append(f"{a.part.name} ({a.vs or a.part.a}): {a.status} -> {b.status}")
        same = "–" if o is None else "holds" if was == c.verdict else "CHANGES"
        rows.append([c.claim.key, was, c.verdict, same, "; ".join(moved)])
    return rows


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--quick", action="store_true",
                   help="nav only, 2 seeds, 1 iteration: checks that the script works")
    p.add_argument("--seeds", type=int, default=10)
    p.add_argument("--tasks", nargs="+", default=None)
    p.add_argument("--workers", type=int, default=None)
    p.add_argument("--out", default=None, help="output directory (default: a temporary one "
                   "for --quick, reproduction-heldout/ otherwise)")
    args = p.parse_args(argv)
    tasks, iterations, seeds = args.tasks, None, args.seeds
    if args.quick:
        tasks, iterations, seeds = ["nav"], 1, 2
    out = args.out or (tempfile.mkdtemp(prefix="refdop-heldout-") if args.quick
                       else os.path.join(ROOT, "reproduction-heldout"))
    wall = run_grid(out, seeds, tasks, iterations, args.workers)
    heldout = judged(os.path.join(out, "results.jsonl"), tasks)
    reported = judged(REPORTED, tasks) if os.path.exists(REPORTED) and not args.quick else None
    print(f"\nheld-out seeds {FIRST_HELDOUT}-{FIRST_HELDOUT + seeds - 1} "
          f"({'; '.join(tasks) if tasks else 'every task'}"
          f"{', 1 iteration' if iterations else ''}): sweep {wall:.0f} s, "
          f"{heldout.family} parts tested together")
    if reported is None:
        print("(no comparison with the reported seeds: --quick runs a grid unlike theirs)")
    rows = compare(reported, heldout)
    head = ["claim", "reported 0-9", f"held-out {FIRST_HELDOUT}+", "verdict"]
    widths = [max(len(r[k]) for r in [*rows, head]) for k in range(4)]
    print("  ".join(h.ljust(w) for h, w in zip(head, widths, strict=True)))
    for r in rows:
        print("  ".join(x.ljust(w) for x, w in zip(r[:4], widths, strict=True))
              + (f"  [{r[4]}]" if r[4] else ""))
    if reported is not None:
        kept = sum(r[3] == "holds" for r in rows)
        print(f"\n{kept} of {len(rows)} verdicts hold on the held-out seeds")
    print(f"results: {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
