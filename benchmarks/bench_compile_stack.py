"""A first Numba compile, called plainly and in a roomy stack (refdop.roomy_stack).

    python benchmarks/bench_compile_stack.py [--tasks nav] [--parts network search]
                                             [--rounds 2]

Each measurement is one fresh interpreter with an empty NUMBA_CACHE_DIR that compiles
one half of a run's kernels (refdop.experiment.kernels: the network's, or the search's
with the simulator's), either called plainly (the reference) or through
roomy_stack.call. Rounds alternate the two, so that a drift of the machine's speed hits
both alike. Printed per (task, half), the best of the rounds: wall, user and system
seconds, the minor page faults (each chunk of Python frames mapped afresh faults its
pages in), and roomy / plain as a ratio. The kernels compiled are the same either way;
only where the compiler's frames live differs.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile

CHILD = """
import json, resource, sys, time
from refdop import roomy_stack
from refdop.experiment.kernels import compile_part
part, task, roomy = sys.argv[1], sys.argv[2], sys.argv[3] == "roomy"
t0 = time.perf_counter()
if roomy:
    roomy_stack.call(compile_part, part, task)
else:
    compile_part(part, task)
wall = time.perf_counter() - t0
r = resource.getrusage(resource.RUSAGE_SELF)
print(json.dumps(dict(wall=wall, user=r.ru_utime, sys=r.ru_stime, faults=r.ru_minflt)))
"""

FIELDS = ("wall", "user", "sys", "faults")


def measure(part: str, task: str, mode: str) -> dict:
    """One compile of `part` for `task` in a fresh interpreter on an empty cache."""
    with tempfile.TemporaryDirectory(prefix="refdop-bench-stack-") as cache:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache,
                   REFDOP_CACHE_DIR=os.path.join(cache, "refdop"))
        out = subprocess.run([sys.executable, "-c", CHILD, part, task, mode], env=env,
                             check=True, capture_output=True, text=True).stdout
    return json.loads(out.strip().splitlines()[-1])


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--tasks", nargs="+", default=["nav"])
    p.add_argument("--parts", nargs="+", default=["network", "search"])
    p.add_argument("--rounds", type=int, default=2)
    args = p.parse_args(argv)
    print(f"first compile on an empty cache, best of {args.rounds} alternating rounds; "
          f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} CPUs")
    print(f"{'task':>8} {'half':>8} {'mode':>6} | {'wall s':>7} {'user s':>7} {'sys s':>6} "
          f"{'faults':>8}")
    for task in args.tasks:
        for part in args.parts:
            runs: dict[str, list[dict]] = {"plain": [], "roomy": []}
            for _ in range(args.rounds):
                for mode in runs:
                    runs[mode].append(measure(part, task, mode))
            best = {m: {f: min(r[f] for r in rs) for f in FIELDS} for m, rs in runs.items()}
            for mode, b in best.items():
                print(f"{task:>8} {part:>8} {mode:>6} | {b['wall']:7.2f} {b['user']:7.2f} "
                      f"{b['sys']:6.2f} {b['faults']:8.0f}")
            ratio = {f: best["roomy"][f] / max(best["plain"][f], 1e-9) for f in FIELDS}
            print(f"{'':>8} {'':>8} {'ratio':>6} | {ratio['wall']:7.2f} {ratio['user']:7.2f} "
                  f"{ratio['sys']:6.2f} {ratio['faults']:8.2f}   (roomy / plain)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
