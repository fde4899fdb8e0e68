"""`python -m refdop.explain TASK [--seed S] [--iteration I] [--step T] [--out DIR]
[--markdown] [--set key=value ...]`: one iteration of DOP as a page you step through.

Writes DIR/index.html (default DIR: runs/explain-TASK-seedS-itI-stepT), one
self-contained page; with --markdown, its static twin DIR/walkthrough-TASK.md with PNG
figures in DIR/walkthrough-TASK/ instead. Bad input gets one line on stderr, exit 2.
"""

from __future__ import annotations

import os

# One BLAS thread, as every command line of refdop (refdop/run.py says why).
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402

from refdop.errors import INPUT_ERRORS, RefdopError  # noqa: E402


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, exit 2, as for every other bad input
        raise RefdopError(message)


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="python -m refdop.explain",
                description="One DOP search call UCT_DOP(s_t) and its iteration's UPDATE, "
                            "every number the code's own, as a page you step through.")
    p.add_argument("task", help="nav, fetch or handover")
    p.add_argument("--seed", type=int, default=0, help="run seed (default 0)")
    p.add_argument("--iteration", type=int, default=2,
                   help="iteration i of Algorithm 1, in [1, iterations] (default 2)")
    p.add_argument("--step", type=int, default=1,
                   help="the t-th search call of that iteration, in [1, T] (default 1)")
    p.add_argument("--out", default=None, help="output directory")
    p.add_argument("--markdown", action="store_true",
                   help="write the Markdown twin with PNG figures instead of the page")
    p.add_argument("--set", dest="overrides", action="append", default=[],
                   metavar="KEY=VALUE", help="override a config key (python -m refdop.run "
                                             "--help lists them), e.g. --set descents=3")
    return p


def main(argv: list[str] | None = None) -> int:
    try:
        args = build_parser().parse_args(argv)
        from refdop.explain import default_out, explain, write_html

        t0 = time.perf_counter()
        w = explain(args.task, args.seed, args.iteration, args.step, args.overrides)
        out = args.out or default_out(args.task, args.seed, args.iteration, args.step)
        if args.markdown:
            from refdop.explain.markdown import write_markdown

            path = write_markdown(w, out)
        else:
            path = write_html(w, out)
        size = os.path.getsize(path)
        print(f"wrote {path} ({size / 1024:.0f} KiB) in {time.perf_counter() - t0:.1f} s")
        return 0
    except INPUT_ERRORS as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except OSError as e:
        print(f"error: cannot write the output: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
