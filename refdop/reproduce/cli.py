"""The command line: `python -m refdop.reproduce [options]` (see the package docstring)."""

from __future__ import annotations

import argparse
import sys

from refdop import algorithms
from refdop.errors import INPUT_ERRORS, RefdopError
from refdop.reproduce.grid import DEFAULT_SEEDS, TASKS

DEFAULT_OUT = "reproduction"


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, exit 2, as for every other bad input
        raise RefdopError(message)


def build_parser() -> argparse.ArgumentParser:
    grid = "; ".join(f"{t}: {', '.join(algorithms.paper_algos(t))}" for t in TASKS)
    p = _Parser(
        prog="python -m refdop.reproduce", formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Reproduce the paper's experiments (Sec. 4): every (task, algorithm, seed) "
                    "run, on local processes or a Dask cluster; then the figures and "
                    "REPRODUCTION.md. Re-running the same command resumes.",
        epilog=f"the paper's grid: {grid}.\nconfig keys: python -m refdop.run --help")
    p.add_argument("--tasks", nargs="+", default=None, metavar="TASK",
                   help=f"tasks to run (default: {' '.join(TASKS)})")
    p.add_argument("--algos", nargs="+", default=None, metavar="ALGO",
                   help="algorithms to run on every task (default: each task's paper set)")
    p.add_argument("--seeds", type=int, default=DEFAULT_SEEDS,
                   help=f"runs per (task, algo) (default {DEFAULT_SEEDS}, as the paper)")
    p.add_argument("--seed", type=int, default=0, help="first seed (default 0)")
    p.add_argument("--iterations", type=int, default=None,
                   help="iterations of every task (default: each task's preset)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a config key of every task (repeatable)")
    p.add_argument("--workers", type=int, default=None,
                   help="local worker processes (default: the number of cores)")
    p.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="run on the Dask cluster of this scheduler, e.g. tcp://host:8786 "
                        "(needs the cluster extra)")
    p.add_argument("--retries", type=int, default=None,
                   help="times a unit is tried again: after its local worker died, or, on "
                        "Dask, after it raised (default 3)")
    p.add_argument("--out", default=DEFAULT_OUT,
                   help=f"output directory (default {DEFAULT_OUT}/)")
    p.add_argument("--report", default=None, metavar="PATH",
                   help="where to write REPRODUCTION.md (default OUT/REPRODUCTION.md)")
    p.add_argument("--quiet", action="store_true", help="no progress bar, no per-run lines")
    return p


def make_executor(args):
    from refdop.reproduce.executors import DEFAULT_RETRIES, DaskExecutor, LocalExecutor

    retries = DEFAULT_RETRIES if args.retries is None else args.retries
    if retries < 0:
        raise RefdopError(f"--retries must be an integer >= 0, got {retries}")
    if args.scheduler is not None:
        return DaskExecutor(args.scheduler, retries)
    return LocalExecutor(args.workers, retries)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    executor = None
    try:
        args = build_parser().parse_args(argv)
        from refdop.reproduce import writer
        from refdop.reproduce.grid import make_grid
        from refdop.reproduce.sweep import Reproduction

        grid = make_grid(args.tasks, args.algos, args.seeds, args.seed, args.set,
                         args.iterations)
        executor = make_executor(args)
        return Reproduction(grid, args.out, executor, args.report, args.quiet,
                            writer.command_line(argv)).run()
    except INPUT_ERRORS as e:
        print(f"refdop: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("\nrefdop: interrupted; finished runs are in results.jsonl, and the same "
              "command resumes", file=sys.stderr)
        return 130
    finally:
        if executor is not None:
            executor.close()
