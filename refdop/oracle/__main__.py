"""The oracle's command line, `refdop-oracle` or `python -m refdop.oracle` (docs/oracle.md).

Exit codes: 0 every case passes, 1 some case fails or is missing, 2 bad input: a bad
argument, a missing, malformed or unsafe file, a directory that cannot be written (one
line on stderr, no traceback).
"""

from __future__ import annotations

import argparse
import sys

from refdop.errors import RefdopError
from refdop.oracle.schema import MAX_SEED

MAX_SAMPLES = 10**7


class UsageError(RefdopError):
    """A command-line argument error (argparse's, as one line)."""


class _Parser(argparse.ArgumentParser):
    """argparse that raises one-line UsageErrors instead of printing usage and exiting."""

    def error(self, message):
        raise UsageError(f"{self.prog}: {' '.join(message.split())} (see --help)")


def _patterns(text: str | None) -> list[str] | None:
    return [p for p in text.split(",") if p] if text else None


def _parser() -> argparse.ArgumentParser:
    ap = _Parser(prog="refdop-oracle", description=__doc__)
    sub = ap.add_subparsers(dest="cmd", required=True, metavar="COMMAND")
    ex = sub.add_parser("export", help="write the conformance vectors to DIR")
    ex.add_argument("dir")
    ex.add_argument("--seed", type=int, default=0, help="seed of the generated inputs, in "
                    "[0, 2**63 - 1]")
    rn = sub.add_parser("run", help="solve DIR's cases with refdop and write them as results")
    rn.add_argument("dir")
    rn.add_argument("--out", required=True)
    rn.add_argument("--select", help="comma-separated globs over case names or stages")
    ck = sub.add_parser("check", help="compare results with the vectors (or with --bands)")
    ck.add_argument("dir", nargs="?", help="the vectors directory")
    ck.add_argument("--results", required=True, help="the directory under test")
    ck.add_argument("--select", help="comma-separated globs over case names or stages")
    ck.add_argument("--bands", help="a bands directory: check end-to-end metrics instead")
    bd = sub.add_parser("bands", help="statistical bands of whole runs and of the simulator")
    bd.add_argument("--task", default="nav", choices=("nav", "fetch", "handover"))
    bd.add_argument("--algo", default="dop")
    bd.add_argument("--seeds", type=int, default=20, help="number of seeds, >= 2")
    bd.add_argument("--out", help="output directory (default oracle-bands/TASK-ALGO)")
    bd.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="config override, e.g. --set iterations=3 (repeatable)")
    bd.add_argument("--samples", type=int, default=20000,
                    help=f"draws per simulator distribution (reset, noise), 1..{MAX_SAMPLES}")
    bd.add_argument("--first-seed", type=int, default=0,
                    help="run seeds first-seed .. first-seed + seeds - 1")
    sc = sub.add_parser("schema", help="print the JSON Schema of manifest.json")
    sc.add_argument("--out", help="write it to this file instead")
    return ap


def _bad_input() -> tuple[type, ...]:
    """The errors that mean bad input: refdop's, and the simulators' when sims is loaded."""
    errors = sys.modules.get("sims.errors")
    return (RefdopError,) + ((errors.SimulatorError,) if errors is not None else ())


def main(argv: list[str] | None = None) -> int:
    try:
        args = _parser().parse_args(argv)
        return _dispatch(args)
    except _bad_input() as e:
        _say(str(e))
    except OSError as e:
        _say(f"{e.filename + ': ' if e.filename else ''}{e.strerror or e}")
    except MemoryError:
        _say("out of memory (an array larger than this machine holds?)")
    return 2


def _say(text: str) -> None:
    print(f"oracle: error: {' '.join(text.split())}", file=sys.stderr)


def _dispatch(args) -> int:
    if args.cmd == "export":
        from refdop.oracle.export import export
        cases = export(args.dir, args.seed)
        print(f"wrote {len(cases)} cases to {args.dir}")
        return 0
    if args.cmd == "run":
        from refdop.oracle.export import run
        n = run(args.dir, args.out, _patterns(args.select))
        print(f"wrote refdop's outputs of {n} cases to {args.out}")
        return 0
    if args.cmd == "check":
        return _check(args)
    if args.cmd == "schema":
        from refdop.oracle import files, schema
        if args.out is None:
            sys.stdout.write(schema.schema_text())
        else:
            files.write_file(args.out, schema.schema_text())
        return 0
    return _bands(args)


def _bands(args) -> int:
    from refdop.oracle.export import check_seed
    if args.seeds < 2:
        raise UsageError(f"bands: --seeds must be an integer >= 2, got {args.seeds}")
    if not 1 <= args.samples <= MAX_SAMPLES:
        raise UsageError(f"bands: --samples must be in [1, {MAX_SAMPLES}], got {args.samples}")
    check_seed(args.first_seed, "--first-seed")
    if args.first_seed + args.seeds - 1 > MAX_SEED:
        raise UsageError(f"bands: the last seed {args.first_seed + args.seeds - 1} exceeds "
                         f"2**63 - 1")
    from refdop.oracle import bands
    out = args.out if args.out is not None else f"oracle-bands/{args.task}-{args.algo}"
    bands.write_bands(out, args.task, args.algo, args.seeds, args.set, args.samples,
                      args.first_seed)
    print(f"wrote bands of {args.seeds} seeds of {args.algo} on {args.task} to {out}")
    return 0


def _check(args) -> int:
    if (args.dir is None) == (args.bands is None):
        raise UsageError("check needs exactly one of DIR (vectors) or --bands BANDS_DIR")
    if args.bands is not None:
        from refdop.oracle import bands
        ok, text = bands.check_bands(args.bands, args.results)
        print(text)
        return 0 if ok else 1
    from refdop.oracle.check import check, table
    results = check(args.dir, args.results, _patterns(args.select))
    print(table(results))
    return 0 if all(r.status == "PASS" for r in results) else 1


if __name__ == "__main__":
    sys.exit(main())
