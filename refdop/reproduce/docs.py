"""Regenerate the marked blocks of the documents from a results file, in place.

    python -m refdop.reproduce.docs                 # README.md, PAPER_NOTES.md,
                                                    # REPRODUCTION.md, docs/reproduce.md
    python -m refdop.reproduce.docs --check         # exit 1 if a block is out of date
    python -m refdop.reproduce.docs --results DIR/results.jsonl FILE.md ...

Every block (refdop.reproduce.blocks) is rewritten from one judgement of the results, so
the verdicts, deviations and numbers of every document agree; the text around the
blocks is never touched. A REPRODUCTION.md written before these blocks existed gets
them in place of its claims section and its count line (and its old sentence calling
every preset value the paper's loses that claim).
"""

from __future__ import annotations

import argparse
import os
import re
import sys

from refdop.errors import INPUT_ERRORS, RefdopError
from refdop.reproduce import blocks

DOCS = ("README.md", "PAPER_NOTES.md", "REPRODUCTION.md", os.path.join("docs", "reproduce.md"))
RESULTS = os.path.join(blocks.ROOT, "reproduction", "results.jsonl")
OLD_COUNT = re.compile(r"^\*\*Claims: [^\n]*$", re.M)
OLD_PRESET = "Each task runs its preset (`refdop.config.preset`: the paper's values, Sec. 4.1-4.4)."
NEW_PRESET = ("Each task runs its preset (`refdop.config.preset`): the paper's values where the "
              "paper gives one (Sec. 4.1-4.4), except the deviations listed below, and our "
              "readings where it gives none (PAPER_NOTES.md, section 2).")


def adopt(text: str, ctx: blocks.Context) -> str:
    """A REPRODUCTION.md without blocks, with its claims section and count line replaced by
    the blocks writer.write would write now; unchanged when it has them."""
    from refdop.reproduce import writer

    if "refdop:claims-full:begin" in text:
        return text
    start = text.find("\n## The paper's claims")
    if start < 0:
        raise RefdopError("REPRODUCTION.md has neither the generated blocks nor a claims "
                          "section; regenerate it with python -m refdop.reproduce --report "
                          "REPRODUCTION.md")
    end = text.find("\n## ", start + 1)
    section = "\n".join(writer.claims_section(ctx))
    text = text[:start + 1] + section + (text[end + 1:] if end >= 0 else "")
    count = "\n".join(blocks.wrap("claims-count", blocks.claims_count(ctx)))
    return OLD_COUNT.sub(lambda _: count, text, count=1).replace(OLD_PRESET, NEW_PRESET)


def regenerate(name: str, text: str, ctx: blocks.Context) -> str:
    """`text` of the document `name` with every block rewritten."""
    if os.path.basename(name) == "REPRODUCTION.md":
        text = adopt(text, ctx)
    return blocks.fill(text, ctx)


def _read(path: str) -> str:
    try:
        with open(path, encoding="utf-8") as fh:
            return fh.read()
    except (OSError, UnicodeDecodeError) as exc:
        raise RefdopError(f"{path}: cannot read ({type(exc).__name__})") from None


def stale(before: str, after: str) -> list[str]:
    """The names of the blocks whose text differs between two versions of a document."""
    old, new = ({m.group(1): m.group(2) for m in blocks.MARKED.finditer(t)}
                for t in (before, after))
    return sorted(n for n in new if old.get(n) != new[n])


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, exit 2, as for every other bad input
        raise RefdopError(message)


def main(argv: list[str] | None = None) -> int:
    try:
        return _main(argv)
    except INPUT_ERRORS as e:
        print(f"refdop: error: {e}", file=sys.stderr)
        return 2


def _main(argv: list[str] | None) -> int:
    p = _Parser(prog="python -m refdop.reproduce.docs",
                description="Regenerate the marked blocks of the documents (claims, "
                            "deviations, seeds, numbers) from a results file.")
    p.add_argument("files", nargs="*", help="documents (default: " + ", ".join(DOCS) + ")")
    p.add_argument("--results", default=RESULTS, help="results.jsonl to judge (default: the "
                   "committed reproduction/results.jsonl)")
    p.add_argument("--choices", default=blocks.CHOICES, help="the choices file "
                   "(default: reproduction/choices.json)")
    p.add_argument("--check", action="store_true", help="write nothing; exit 1 when a block "
                   "is out of date")
    args = p.parse_args(argv)
    from refdop.reproduce.stats import load_runs
    from refdop.storage.outdir import write_atomic

    if not os.path.exists(args.results):
        raise RefdopError(f"{args.results}: no such results file; run python -m "
                          "refdop.reproduce first, or pass --results")
    ctx = blocks.context(load_runs(args.results), args.choices)
    files = args.files or [os.path.join(blocks.ROOT, d) for d in DOCS
                           if os.path.exists(os.path.join(blocks.ROOT, d))]
    out_of_date = 0
    for path in files:
        before = _read(path)
        after = regenerate(path, before, ctx)
        names = blocks.names_in(after)
        changed = stale(before, after) if after != before else []
        if after != before and not changed:
            changed = ["(blocks added)"]
        out_of_date += bool(changed)
        if args.check:
            state = "out of date: " + ", ".join(changed) if changed else "up to date"
        else:
            if after != before:
                write_atomic(path, after.encode("utf-8"))
            state = "updated: " + ", ".join(changed) if changed else "up to date"
        print(f"{os.path.relpath(path)}: {len(names)} block(s), {state}")
    return 1 if args.check and out_of_date else 0


if __name__ == "__main__":
    sys.exit(main())
