"""The main job's wall time: `python -m refdop.run nav`, cold and warm, one worker and every
core, and the paper's three-algorithm comparison.

    python benchmarks/bench_main.py [--runs 2] [--no-compare] [--baseline DIR]
                                    [-- extra refdop.run args]

Runs the default main job in fresh interpreters: first with an empty NUMBA_CACHE_DIR
and REFDOP_CACHE_DIR (cold: every kernel compiles, every table is built), then with
those caches filled (warm), once with the default
workers (one seed per core) and once with --workers 1. Prints each wall time beside its
target (12 s warm, 20 s cold, on 2 cores) as a ratio, the CPU time of the processes
beside the wall time, and the warm runs' split into the training search, network
training, the planner evaluation and the policy evaluation, from the `timing` fields of
results.jsonl (CPU seconds summed over the seeds); the rest of the CPU time (imports, JIT
loading, figure, checkpoints, worker start-up) is reported as overhead. Also checks that
the two warm runs wrote the same results (timing aside).

With --baseline DIR (a checkout of an earlier commit, e.g. `git worktree add DIR REV`),
the same sequential job also runs from DIR's code (PYTHONPATH=DIR, its own warm cache),
and each part of the split is printed beside the baseline's as a ratio: the planner
evaluation must not get slower than it was.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time

BUDGET = {"cold": 20.0, "warm": 12.0, "warm, --workers 1": 12.0, "comparison": 90.0}
COMPARISON = ["--algo", "vanilla-uct,random-uct,dop"]


def run_once(cache: str, out: str, extra: list[str], code: str | None = None
             ) -> tuple[float, float]:
    """(wall seconds, CPU seconds of the run and its worker processes); `code`: run the
    refdop checkout in that directory instead of the installed one."""
    env = dict(os.environ)
    if cache:  # both caches: Numba's kernels and refdop's tables (sims.disk_cache)
        env.update(NUMBA_CACHE_DIR=cache, REFDOP_CACHE_DIR=os.path.join(cache, "refdop"))
    if code is not None:
        env["PYTHONPATH"] = code
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "refdop.run", "nav", "--quiet", "--out", out, *extra],
                   env=env, check=True, cwd=code)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return wall, (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def metrics(out: str) -> dict:
    with open(os.path.join(out, "results.jsonl"), encoding="utf-8") as fh:
        rows = [json.loads(ln) for ln in fh if ln.strip()]
    return {(r["algo"], r["seed"], r["iteration"]): r["metrics"] for r in rows}


def split(out: str) -> dict[str, float]:
    parts = {"search": 0.0, "train": 0.0, "eval_planner": 0.0, "eval_policy": 0.0}
    with open(os.path.join(out, "results.jsonl"), encoding="utf-8") as fh:
        for line in fh:
            t = json.loads(line)["timing"]
            for k in parts:
                parts[k] += t.get(k, 0.0)
    return parts


def report(name: str, wall: float, cpu: float, parts: dict | None) -> None:
    """One line per run. `cpu` counts this process's waited-for children only: worker
    processes started by a fork server are not among them, so with parallel seeds the
    seconds of work are the split's sum (each seed's own wall time), not `cpu`."""
    budget = BUDGET[name]
    inside = sum(parts.values()) if parts is not None else 0.0
    cpu_text = f"{cpu:6.1f} s CPU" if cpu >= inside else f"{inside:6.1f} s of work in workers"
    print(f"  {name:<18}: {wall:6.1f} s wall, {cpu_text}   target {budget:4.0f} s   "
          f"ratio {wall / budget:.2f} of target")
    if parts is not None:
        rest = f"{cpu - inside:.1f}" if cpu >= inside else "not counted (worker processes)"
        print(f"      split (s over the seeds): training search {parts['search']:.1f}, "
              f"network training {parts['train']:.1f}, planner evaluation "
              f"{parts['eval_planner']:.1f}, policy evaluation {parts['eval_policy']:.1f}, "
              f"overhead (imports, JIT load, figure, checkpoints) {rest}")


def baseline_split(code: str, tmp: str, runs: int, extra: list[str]) -> tuple:
    """The best of `runs` warm sequential runs of the checkout `code` (its CLI may predate
    --workers: an earlier main job ran its seeds in one process), with the checkout's own
    Numba cache, warmed by a first run: (wall, split, metrics)."""
    cache = None
    helps = subprocess.run([sys.executable, "-m", "refdop.run", "--help"], cwd=code,
                           env=dict(os.environ, PYTHONPATH=code), capture_output=True,
                           text=True).stdout
    if "--workers" in helps:  # its seeds would run on every core otherwise
        extra = ["--workers", "1", *extra]
    run_once(cache, os.path.join(tmp, "baseline-warm-up"), extra, code)
    best = None
    for k in range(runs):
        out = os.path.join(tmp, f"baseline-{k}")
        wall, _ = run_once(cache, out, extra, code)
        if best is None or wall < best[0]:
            best = (wall, split(out), metrics(out))
    return best


def compare_baseline(code: str, base: tuple, ours: tuple) -> None:
    (b_wall, b_parts, b_metrics), (wall, _, parts, mine) = base, ours
    print(f"  against the baseline {code} (sequential, warm): wall {wall:.1f} s against "
          f"{b_wall:.1f} s, ratio {wall / b_wall:.2f}; results "
          f"{'identical' if mine == b_metrics else 'different'} (timing aside)")
    for k, name in (("search", "training search"), ("train", "network training"),
                    ("eval_planner", "planner evaluation"),
                    ("eval_policy", "policy evaluation")):
        ratio = parts[k] / b_parts[k] if b_parts[k] else float("nan")
        print(f"      {name:<19} {parts[k]:6.1f} s against {b_parts[k]:6.1f} s   "
              f"ratio {ratio:.2f}")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--runs", type=int, default=2, help="warm runs (the best is reported)")
    p.add_argument("--no-compare", action="store_true", help="skip the three-algorithm run")
    p.add_argument("--baseline", metavar="DIR", help="a checkout of an earlier commit to "
                   "compare the sequential job's split with")
    p.add_argument("extra", nargs="*", help="extra arguments for refdop.run")
    args = p.parse_args()
    compare = base = None
    with tempfile.TemporaryDirectory() as tmp:
        cache = os.path.join(tmp, "numba-cache")
        cold = run_once(cache, os.path.join(tmp, "cold"), args.extra)
        runs = {}
        for name, workers in (("warm", []), ("warm, --workers 1", ["--workers", "1"])):
            best = None
            for k in range(args.runs):
                out = os.path.join(tmp, f"{len(runs)}-{k}")
                wall, cpu = run_once(cache, out, [*workers, *args.extra])
                if best is None or wall < best[0]:
                    best = (wall, cpu, split(out), metrics(out))
            runs[name] = best
        if not args.no_compare:
            out = os.path.join(tmp, "compare")
            compare = (*run_once(cache, out, [*COMPARISON, *args.extra]), split(out))
        if args.baseline:
            base = baseline_split(os.path.abspath(args.baseline), tmp, args.runs, args.extra)
    print(f"python -m refdop.run nav (the default main job), fresh interpreters, "
          f"{os.cpu_count()} cores")
    report("cold", *cold, None)
    for name, (wall, cpu, parts, _) in runs.items():
        report(name, wall, cpu, parts)
    one, many = runs["warm, --workers 1"], runs["warm"]
    print(f"  every core / one worker: {many[0] / one[0]:.2f} x the wall time; results "
          f"{'identical' if one[3] == many[3] else 'DIFFERENT'} (timing aside)")
    print(f"  cold / warm: {cold[0] / many[0]:.2f} x (the difference is the first Numba compile)")
    if compare is not None:
        wall, cpu, parts = compare
        report("comparison", wall, cpu, parts)
    if base is not None:
        compare_baseline(args.baseline, base, one)


if __name__ == "__main__":
    main()
