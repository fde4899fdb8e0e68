"""The command line: `python -m refdop.reproduce [options]` (see the package docstring).

Bad input and faults are one line on stderr and exit 2, before any work where they can
be known then: the arguments (each integer in its range, the config's keys below their
maxima: refdop.experiment.validate), the scheduler's address, the paths (--out, --report:
no link, device or directory where a file goes), a config that cannot fit or end.
SIGINT and SIGTERM stop it with one line and exit 130 or 143: the worker processes are
stopped first, and the same command resumes.
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading

from refdop import algorithms
from refdop.errors import INPUT_ERRORS, RefdopError
from refdop.reproduce.grid import DEFAULT_SEEDS, TASKS

DEFAULT_OUT = "reproduction"


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, exit 2, as for every other bad input
        raise RefdopError(message)


def build_parser() -> argparse.ArgumentParser:
    grid = "; ".join(f"{t}: {', '.join(algorithms.grid_algos(t))}" for t in TASKS)
    p = _Parser(
        prog="python -m refdop.reproduce", formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Reproduce the paper's experiments (Sec. 4): every (task, algorithm, seed) "
                    "run, on local processes or a Dask cluster; then the figures and "
                    "REPRODUCTION.md. Re-running the same command resumes.",
        epilog=f"the default grid (the paper's algorithms, then the reference planners and "
               f"diagnostics): {grid}.\nconfig keys: python -m refdop.run --help")
    p.add_argument("--tasks", nargs="+", default=None, metavar="TASK",
                   help=f"tasks to run (default: {' '.join(TASKS)})")
    p.add_argument("--algos", nargs="+", default=None, metavar="ALGO",
                   help="algorithms to run on every task (default: the grid below)")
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


MAX_RETRIES = 100


def make_executor(args):
    from refdop.experiment.executors import DEFAULT_RETRIES, LocalExecutor, check_workers
    from refdop.reproduce.cluster import DaskExecutor

    retries = DEFAULT_RETRIES if args.retries is None else args.retries
    if retries < 0:
        raise RefdopError(f"--retries must be an integer >= 0, got {retries}")
    if retries > MAX_RETRIES:
        raise RefdopError(f"--retries must be an integer in [0, {MAX_RETRIES}], got {retries}")
    if args.scheduler is not None:
        return DaskExecutor(args.scheduler, retries)
    if args.workers is not None:
        check_workers(args.workers)
    return LocalExecutor(args.workers, retries)


def check_paths(args) -> None:
    """--out and --report name a directory and a file, neither empty nor holding a NUL."""
    for name, value in (("--out", args.out), ("--report", args.report)):
        if value is not None and (not value.strip() or "\0" in value):
            raise RefdopError(f"{name} must be a path, got {value!r}")
    if args.report is not None and args.report.endswith(("/", "\\")):
        raise RefdopError(f"--report must name a file, got the directory {args.report!r}")


def check_bounds(grid) -> None:
    """Every task's config and every algorithm's parameters below their maxima, and the
    seeds below 2**63 (refdop.experiment.validate), before anything is built."""
    from refdop.experiment import validate

    validate.check_seeds(grid.seeds[0], len(grid.seeds))
    for t in grid.tasks:
        for a in grid.algos[t]:
            config, params = algorithms.from_run_config(a, grid.run_config(t, a))
            validate.check_bounds(config, params)


def main(argv: list[str] | None = None) -> int:
    from refdop.run import Terminated, _on_sigterm, _one_line

    argv = sys.argv[1:] if argv is None else list(argv)
    executor = None
    main_thread = threading.current_thread() is threading.main_thread()
    handlers = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
    if main_thread:
        signal.signal(signal.SIGTERM, _on_sigterm)
        signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        args = build_parser().parse_args(argv)
        check_paths(args)
        from refdop.experiment import validate
        from refdop.reproduce import writer
        from refdop.reproduce.grid import make_grid
        from refdop.reproduce.sweep import Reproduction

        if args.seeds > validate.MAX_SEEDS:  # before make_grid builds the list
            validate.check_seeds(args.seed, args.seeds)
        grid = make_grid(args.tasks, args.algos, args.seeds, args.seed, args.set,
                         args.iterations)
        check_bounds(grid)
        executor = make_executor(args)
        return Reproduction(grid, args.out, executor, args.report, args.quiet,
                            writer.command_line(argv)).run()
    except INPUT_ERRORS as e:
        print(f"refdop: error: {_one_line(e)}", file=sys.stderr, flush=True)
        return 2
    except KeyboardInterrupt as e:
        for sig in (signal.SIGINT, signal.SIGTERM):  # a second signal: no traceback
            signal.signal(sig, signal.SIG_IGN)
        signum = e.signum if isinstance(e, Terminated) else signal.SIGINT
        print(f"refdop: interrupted ({signal.Signals(signum).name}); finished runs are in "
              "results.jsonl, and the same command resumes", file=sys.stderr, flush=True)
        return 128 + signum
    finally:
        if executor is not None:
            executor.close()
        if main_thread:
            for sig, h in handlers.items():
                signal.signal(sig, h if callable(h) or h in (signal.SIG_IGN, signal.SIG_DFL)
                              else signal.SIG_DFL)
