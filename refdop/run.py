"""The command line: `python -m refdop.run TASK [options]`.

    python -m refdop.run nav                                   # DOP, the paper's setup
    python -m refdop.run nav --algo vanilla-uct,random-uct,dop # the paper's comparison
    python -m refdop.run fetch --seeds 2 --set T=5 --out runs/x

It runs every (algo, seed) pair, prints a progress bar and a per-iteration table,
and writes to the output directory:

    manifest.json        the sweep's identity (task, config, simulator), written first
    results.jsonl        one line per (task, algo, seed, iteration), flushed at once
    figure.png           the paper-style figure (rewards; explored states)
    qnet-seed<S>.npz     DOP's trained Q-network, one per seed, and its .sha256
                         (qnet-<algo>-seed<S>.npz for another algorithm with a network)

The seeds run on every core (--workers, default the number of cores; a sweep too small
to pay for starting worker processes runs in this one; --workers 1 always does).
Re-running with the same --out resumes: finished runs are skipped, unfinished
ones are recomputed from their seed and only their missing iterations appended;
another task or config is refused. Bad input and faults (a full disk, a read-only
file, a link or a device where a file goes, too little memory or time for the config)
get one line on stderr and exit code 2; Ctrl-C (SIGINT) and SIGTERM stop with one
line, exit 130 and 143, from the moment the command starts.
"""

from __future__ import annotations

import gc
import os
import signal
import sys


def _early_stop(signum, frame):
    """SIGINT or SIGTERM before main() runs (the imports take a second): one line, and
    nothing was written yet."""
    os.write(2, f"refdop: interrupted ({signal.Signals(signum).name}) before the sweep "
                "started; nothing was written\n".encode())
    os._exit(128 + signum)


# In place before any slow import or JIT load when this is the program (python -m
# refdop.run); main() replaces them. Imported as a library, the caller's handlers stay.
if __name__ == "__main__":
    for _sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(_sig, _early_stop)

# One BLAS thread, set before NumPy loads: the network's matmuls are tiny, and a second
# OpenBLAS thread slows them down, by 25x when another process shares the cores
# (measured; PAPER_NOTES.md, "Speed"). An explicit setting in the environment wins.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import threading  # noqa: E402
import time  # noqa: E402

from refdop import algorithms  # noqa: E402
from refdop import config as cfg  # noqa: E402
from refdop.errors import INPUT_ERRORS, RefdopError  # noqa: E402

DEFAULT_SEEDS = 10
TASKS = ("nav", "fetch", "handover")


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, exit 2, as for every other bad input
        raise RefdopError(message)


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(
        prog="python -m refdop.run", formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Run DOP (Riccio et al., AAMAS 2018) and its UCT baselines on a task, "
                    "and write results.jsonl, figure.png and checkpoints.",
        epilog=f"tasks: {', '.join(TASKS)}\nalgorithms: {', '.join(algorithms.names())}\n\n"
               "config keys (--set key=value; defaults are the paper's, Sec. 4.1; "
               "per-task presets: " + "; ".join(f"{t}: {v}" for t, v in cfg.PRESETS.items())
               + "):\n" + cfg.help_table() + _params_help() + _maxima_help())
    p.add_argument("task", help=f"one of {', '.join(TASKS)}")
    p.add_argument("--algo", default="dop",
                   help="comma-separated algorithms, e.g. vanilla-uct,random-uct,dop "
                        "(default: dop)")
    p.add_argument("--seeds", type=int, default=DEFAULT_SEEDS,
                   help=f"number of seeds per algorithm (default {DEFAULT_SEEDS}; the paper "
                        "averages 10)")
    p.add_argument("--seed", type=int, default=0, help="first seed; N runs use S..S+N-1")
    p.add_argument("--iterations", type=int, default=None,
                   help="iterations I (default: the task's preset)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a config key (repeatable)")
    p.add_argument("--workers", type=int, default=None,
                   help="worker processes, one seed each (default: the number of cores, "
                        "or this process alone for a sweep too small to pay for them; "
                        "1: every seed in this process, in lockstep)")
    p.add_argument("--out", default=None, help="output directory "
                   "(default runs/<task>-<algos>-<timestamp>)")
    p.add_argument("--quiet", action="store_true", help="no progress bar and no table")
    return p


def _maxima_help() -> str:
    """The integer keys' upper bounds (refdop.experiment.validate), and the estimates'."""
    from refdop.experiment import validate

    keys = ", ".join(f"{k} {v}" for k, v in validate.MAXIMA.items())
    return (f"\n\nupper bounds of the integer keys: {keys}; every algorithm's own integer key "
            f"at most {validate.OWN_MAXIMUM}; --seeds at most {validate.MAX_SEEDS}, seeds "
            "below 2**63. Below "
            "them, a config whose memory estimate does not fit, or whose time estimate (a "
            "lower bound) exceeds a day of one core, is refused before it starts.")


def _params_help() -> str:
    """The algorithms' own keys, one block per algorithm that has any."""
    out = []
    for name in algorithms.names():
        t = algorithms.get(name).params_type
        if t is not None:
            out.append(f"\n\n{algorithms.label(name)}'s own keys:\n" + cfg.help_table(t))
    return "".join(out)


def resolve(args) -> tuple[cfg.Config, list[str], dict]:
    """The validated config, algorithm list and each algorithm's own parameters of the
    parsed arguments: every value in its range (refdop.experiment.validate), before
    anything is built."""
    from refdop.experiment import validate

    if args.task not in TASKS:
        raise RefdopError(f"unknown task {args.task!r}; choose one of {', '.join(TASKS)}")
    algos = [a.strip() for a in args.algo.split(",") if a.strip()]
    for a in algos:
        algorithms.get(a)  # one error line naming the known algorithms
    if not algos or len(set(algos)) != len(algos):
        raise RefdopError(f"--algo must list distinct algorithms, got {args.algo!r}")
    core, own = algorithms.split_sets(args.set, algos)
    config = cfg.with_overrides(cfg.preset(args.task), core)
    if args.iterations is not None:
        config = cfg.with_overrides(config, [f"iterations={args.iterations}"])
    params = {a: algorithms.get(a).make_params(own[a]) for a in algos}
    for a in algos:
        validate.check_bounds(config, params[a])
    if args.seeds < 1:
        raise RefdopError(f"--seeds must be an integer >= 1, got {args.seeds}")
    if args.seed < 0:
        raise RefdopError(f"--seed must be an integer >= 0, got {args.seed}")
    validate.check_seeds(args.seed, args.seeds)
    if args.workers is not None:
        from refdop.experiment.executors import check_workers

        check_workers(args.workers)
    return config, algos, params


def prepare_out(path: str | None, task: str, algos: list[str]) -> str:
    """The output directory, made if need be. What goes in it is the sweep's business
    (refdop.storage.outdir): the manifest first, under the lock."""
    from refdop.storage.files import make_dirs

    if path is None:
        path = os.path.join("runs", f"{task}-{'+'.join(algos)}-{time.strftime('%Y%m%d-%H%M%S')}")
    if not path.strip():
        raise RefdopError(f"--out must name a directory, got {path!r}")
    try:
        make_dirs(path, follow=True)
    except RefdopError as e:
        raise RefdopError(f"cannot write to --out {path!r}: {e}") from None
    if not os.access(path, os.W_OK | os.X_OK):
        raise RefdopError(f"cannot write to --out {path!r}: permission denied")
    return path


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised where the program is, so that it stops as Ctrl-C (SIGINT) does."""

    def __init__(self, signum: int):
        super().__init__(signum)
        self.signum = signum


def _on_sigterm(signum, frame):
    raise Terminated(signum)


def _one_line(text: str) -> str:
    return " ".join(str(text).split())


def _stop(err: BaseException) -> int:
    """Report an interruption in one line, stderr's first, and return 128 + the signal."""
    for sig in (signal.SIGINT, signal.SIGTERM):  # a second signal must not print a traceback
        signal.signal(sig, signal.SIG_IGN)
    signum = err.signum if isinstance(err, Terminated) else signal.SIGINT
    print(f"refdop: interrupted ({signal.Signals(signum).name}); what finished is in "
          "results.jsonl, and the same command resumes", file=sys.stderr, flush=True)
    return 128 + signum


def main(argv: list[str] | None = None) -> int:
    """The CLI. Exit 0 when done, 2 with one line on stderr for bad input or a fault
    (a full disk, an unwritable file, too little memory), 130 for SIGINT, 143 for SIGTERM."""
    handlers = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, _on_sigterm)
        signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        args = build_parser().parse_args(argv)
        config, algos, params = resolve(args)
        out = prepare_out(args.out, args.task, algos)
        if args.workers != 1 and (os.cpu_count() or 1) > 1:
            # a pool may follow: its fork server imports while this process sets up
            from refdop.experiment.executors import start_fork_server

            start_fork_server()
        from refdop import roomy_stack
        from refdop.experiment.sweep import Sweep  # heavy imports only after the input is checked

        sweep = Sweep(args.task, algos, config, list(range(args.seed, args.seed + args.seeds)),
                      out, quiet=args.quiet, params=params, workers=args.workers)
        roomy_stack.call(sweep.run)  # the runs of this process compile kernels
    except INPUT_ERRORS as e:
        return _fail(e)
    except KeyboardInterrupt as e:
        return _stop(e)
    except MemoryError as e:
        return _fail(f"out of memory ({_one_line(e) or 'MemoryError'}); lower T, "
                     "eval_episodes or hidden, or --seeds")
    except OSError as e:
        where = f"{e.filename}: " if e.filename else ""
        return _fail(f"{where}{e.strerror or _one_line(e)}")
    finally:
        if threading.current_thread() is threading.main_thread():
            for sig, h in handlers.items():
                if h is _early_stop:  # the command is over: back to Python's own
                    h = signal.default_int_handler if sig == signal.SIGINT else signal.SIG_DFL
                signal.signal(sig, h if h is not None else signal.SIG_DFL)
    return 0


def _fail(err) -> int:
    print(f"refdop: error: {_one_line(err)}", file=sys.stderr, flush=True)
    return 2


if __name__ == "__main__":
    code = main()
    # The process ends here. Frozen, the objects of Numba's and Matplotlib's modules stay
    # out of the collector's passes at shutdown, which otherwise take most of a second.
    gc.freeze()
    sys.exit(code)
