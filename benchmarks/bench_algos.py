"""One nav iteration of every registered algorithm: wall time, simulator calls, network
updates, and time per simulator transition, as a ratio to DOP's.

    python benchmarks/bench_algos.py [--task nav] [--repeats 3] [--set key=value ...]
    python benchmarks/bench_algos.py --quick        # one repeat, T = 2

Each algorithm runs its first training iteration (collect + update; the evaluations
are off, so only training is timed) in this process, after one warm-up iteration on
another seed so that Numba's kernels are loaded. The target: no algorithm is more
than 3x slower per simulator transition than DOP (the reference planners, which take
no transition in training, show '-').
"""

from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

from refdop import algorithms  # noqa: E402
from refdop import config as cfg  # noqa: E402
from refdop.experiment.harness import Run, make_sim  # noqa: E402

TARGET = 3.0


def one_iteration(task: str, algo: str, config: cfg.Config, seed: int) -> dict:
    run = Run(make_sim(task, config), config, seed, algo)
    t0 = time.perf_counter()
    rec = next(run.iterations())
    wall = time.perf_counter() - t0
    m = rec.metrics
    return dict(wall=wall, train=rec.timing["train"], sim_calls=m["sim_calls"],
                updates=m["updates"] or 0)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--task", default="nav")
    p.add_argument("--repeats", type=int, default=3, help="timed iterations (best is kept)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--quick", action="store_true", help="one repeat, T = 2")
    a = p.parse_args()
    if a.quick:
        a.repeats, a.set = 1, ["T=2", *a.set]
    config = cfg.with_overrides(cfg.preset(a.task), a.set + ["iterations=1",
                                                             "eval_planner=false",
                                                             "eval_episodes=1",
                                                             "eval_horizon=1"])
    rows = {}
    for algo in algorithms.names():
        one_iteration(a.task, algo, config, 99)  # warm-up: load the kernels
        runs = [one_iteration(a.task, algo, config, s) for s in range(a.repeats)]
        rows[algo] = min(runs, key=lambda r: r["wall"])
    ref = rows["dop"]["wall"] / max(rows["dop"]["sim_calls"], 1)
    print(f"{a.task}: one training iteration per algorithm (best of {a.repeats}), 1 thread")
    print(f"{'algo':>12} {'wall s':>8} {'train s':>8} {'sim calls':>10} {'updates':>8} "
          f"{'us/transition':>14} {'vs DOP':>7}")
    for algo, r in rows.items():
        name = f"{algorithms.label(algo):>12} {r['wall']:8.3f} {r['train']:8.3f} " \
            f"{r['sim_calls']:10d} {r['updates']:8d}"
        if not r["sim_calls"]:
            print(f"{name} {'-':>14} {'-':>7}")
            continue
        per = r["wall"] / r["sim_calls"]
        flag = "" if per / ref <= TARGET else f"  over the {TARGET:g}x target"
        print(f"{name} {per * 1e6:14.1f} {per / ref:7.2f}{flag}")


if __name__ == "__main__":
    main()
