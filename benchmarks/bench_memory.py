"""Memory: a sweep's peak RSS against its number of seeds, and the estimate against RSS.

    python benchmarks/bench_memory.py [--seeds 1,10,100] [--quick]

1. Peak RSS of `python -m refdop.run nav --seeds N --iterations I` for N = 1, 10, 100
   (DOP, the paper's nav config otherwise), each in a fresh interpreter, for I = 1 (every
   seed finishes at once) and I = 2 (seeds stepped in lockstep, in groups of at most
   refdop.experiment.sweep.LOCKSTEP_BYTES of estimated memory). The reference is the peak of N = 1:
   a sweep's memory must not grow with its finished seeds (it grew by about 33 MB a
   seed when every finished run was kept until its algorithm's last seed).
2. refdop.experiment.memory.estimate against the measured peak RSS (VmHWM) of one run, for configs
   where each part dominates in turn (dataset, network, evaluation batch, planner
   evaluation, tree). The reference is the measurement: the ratio must stay within
   [0.5, 2]; "+part" compares what the run adds to the interpreter alone.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

SWEEP = ("import sys; from refdop.experiment import memory; from refdop.run import main; "
         "rc = main(sys.argv[1:]); print(memory.peak_rss()); sys.exit(rc)")

ONE_RUN = r"""
import json, sys
import sims
from refdop import config as cfg
from refdop.experiment import memory
from refdop.experiment.harness import Run
task, algo, *sets = sys.argv[1:]
c = cfg.with_overrides(cfg.preset(task), sets)
sim = sims.make(task, noise=c.noise)
warm = cfg.with_overrides(cfg.preset(task), ["T=1", "iterations=1", "eval_episodes=1"])
for _ in Run(sim, warm, 0, algo).iterations():
    pass
import matplotlib.pyplot  # noqa: F401  (as the CLI has it)
base = memory.peak_rss()
for _ in Run(sim, c, 0, algo).iterations():
    pass
peak = memory.peak_rss()
est = memory.estimate(c, sim, algo)
print(json.dumps(dict(base=base, peak=peak, total=est.total, variable=est.variable,
                      parts=est.describe())))
"""

CASES = [  # (what dominates, task, algo, --set values)
    ("dataset", "nav", "dop", ["dataset_rollouts=true", "T=200", "iterations=1"]),
    ("network (hidden)", "nav", "dop", ["hidden=2048", "T=5", "iterations=2"]),
    ("network (conv_filters)", "fetch", "dop", ["conv_filters=64", "T=5", "iterations=2",
                                                "eval_planner=false"]),
    ("evaluation", "nav", "vanilla-uct", ["eval_episodes=200000", "T=2", "iterations=1",
                                          "eval_planner=false"]),
    ("evaluation (Q rows)", "nav", "dop", ["eval_episodes=20000", "T=2", "iterations=1",
                                           "eval_planner=false"]),
    ("planner evaluation", "fetch", "dop", ["T=5", "iterations=2"]),
    ("tree", "nav", "vanilla-uct", ["T=100", "iterations=2"]),
    ("paper's nav", "nav", "dop", []),
]

MB = 2**20


def sweep_peak(seeds: int, iterations: int, out: str) -> tuple[int, float]:
    t0 = time.perf_counter()
    p = subprocess.run([sys.executable, "-c", SWEEP, "nav", "--seeds", str(seeds),
                        "--iterations", str(iterations), "--quiet", "--out", out],
                       capture_output=True, text=True, check=True)
    return int(p.stdout.split()[-1]), time.perf_counter() - t0


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", default="1,10,100", help="seed counts (default 1,10,100)")
    p.add_argument("--quick", action="store_true", help="only I = 1, and fewer estimate cases")
    args = p.parse_args()
    counts = [int(x) for x in args.seeds.split(",")]
    print("1. peak RSS of `python -m refdop.run nav --seeds N --iterations I` (DOP), fresh "
          "interpreter; reference: N = 1")
    with tempfile.TemporaryDirectory() as tmp:
        for iterations in ((1,) if args.quick else (1, 2)):
            ref = None
            for n in counts:
                peak, secs = sweep_peak(n, iterations, os.path.join(tmp, f"i{iterations}-{n}"))
                ref = ref or peak
                per = (peak - ref) / MB / (n - counts[0]) if n > counts[0] else 0.0
                print(f"  I={iterations} seeds={n:>4}: peak {peak / MB:7.1f} MB   ratio to "
                      f"seeds={counts[0]} {peak / ref:5.2f}   {per:+6.2f} MB a seed   "
                      f"({secs:5.1f} s)")
    print("\n2. refdop.experiment.memory.estimate vs measured peak RSS of one run (fresh "
          "interpreter); reference: the measurement")
    for what, task, algo, sets in (CASES[1:2] + CASES[-1:] if args.quick else CASES):
        r = subprocess.run([sys.executable, "-c", ONE_RUN, task, algo, *sets],
                           capture_output=True, text=True)
        if r.returncode:
            print(f"  {what:<22} failed: {(r.stderr.strip().splitlines() or ['?'])[-1]}")
            continue
        m = json.loads(r.stdout)
        added = m["peak"] - m["base"]
        print(f"  {what:<22} {task} {algo} {' '.join(sets) or '(defaults)'}\n"
              f"  {'':<22} measured {m['peak'] / MB:6.1f} MB (+{added / MB:6.1f} over the "
              f"interpreter)   estimated {m['total'] / MB:6.1f} MB (+{m['variable'] / MB:6.1f})"
              f"   ratio {m['total'] / m['peak']:4.2f} (+part {m['variable'] / max(added, 1):4.2f})"
              f"\n  {'':<22} estimate: {m['parts']}")


if __name__ == "__main__":
    main()
