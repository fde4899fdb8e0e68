"""Compile every Numba kernel once, so that later processes load them from the cache.

    python -m refdop.warmup [--tasks handover fetch nav] [--quiet]

refdop's kernels are `@njit(cache=True)`: the first process that calls one compiles it
(the search kernel once per simulator, the network's kernels once per dtype) and writes
it to Numba's cache (NUMBA_CACHE_DIR, else `__pycache__` beside the source); every later
process loads it in milliseconds. A fresh checkout therefore pays a few minutes of
compiling, spread over its first runs. This command pays it up front, by running what
calls the kernels at the smallest sizes: the float32 network as training runs it and
the float64 reference network, every registered algorithm for one iteration of each
task, the explainer's search (its trace) and the oracle's export (every simulator
case). What it computes is thrown away.

The test suite starts it in the background (tests/conftest.py), so that the second core
compiles what the tests reach later while the first runs the tests: both processes
write the same cache, and a kernel compiled twice is only time lost, never a
different result.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import sys
import tempfile

from refdop import roomy_stack
from refdop.experiment import kernels

#: tasks in the order they compile: the tests reach nav first, so a warm-up that runs
#: beside them does the others first
ORDER = ("handover", "fetch", "nav")
TINY = ["--seeds", "1", "--iterations", "1", "--quiet", "--workers", "1", "--set", "T=1",
        "--set", "eval_episodes=1", "--set", "eval_horizon=2", "--set", "eval_descents=1",
        "--set", "passes=1"]


#: the networks' kernels, compiled before any task's (refdop.experiment.kernels)
NETWORKS = {"training network": lambda: kernels.training_network("nav"),
            "reference network": kernels.reference_network}


def steps(tasks: tuple[str, ...], out: str) -> list[tuple[str, list[str]]]:
    """(module, argv) of every command the warm-up runs, in order: the networks first,
    which every learning test needs, then the tasks."""
    from refdop import algorithms

    out_steps: list[tuple[str, list[str]]] = [(name, []) for name in NETWORKS]
    for task in tasks:
        algos = ",".join(algorithms.grid_algos(task))  # every algorithm that runs on task
        out_steps.append(("refdop.run", [task, "--algo", algos, "--out", f"{out}/run-{task}",
                                         *TINY]))
        out_steps.append(("refdop.explain", [task, "--iteration", "1", "--markdown",
                                             "--out", f"{out}/explain-{task}", "--set",
                                             "T=1", "--set", "H=2"]))
    out_steps.append(("refdop.oracle", ["export", f"{out}/oracle"]))
    return out_steps


def run_step(module: str, argv: list[str]) -> int:
    """Run one command's main() in this process (its output swallowed); its exit code."""
    import importlib

    if module in NETWORKS:
        NETWORKS[module]()
        return 0

    mod = importlib.import_module(module)
    main = getattr(mod, "main", None) or importlib.import_module(f"{module}.__main__").main
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
        return int(main(argv) or 0)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m refdop.warmup",
                                description=__doc__.splitlines()[0])
    p.add_argument("--tasks", nargs="+", default=list(ORDER), choices=ORDER,
                   help="tasks to compile for (default: all, handover first)")
    p.add_argument("--quiet", action="store_true", help="print nothing")
    args = p.parse_args(argv)
    failed = 0
    with tempfile.TemporaryDirectory(prefix="refdop-warmup-") as out:
        for module, step_argv in steps(tuple(args.tasks), out):
            rc = roomy_stack.call(run_step, module, step_argv)
            failed += rc != 0
            if not args.quiet:
                print(f"{module} {' '.join(step_argv[:1])}: {'done' if rc == 0 else rc}",
                      flush=True)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
