"""One source of truth: README.md, PAPER_NOTES.md, REPRODUCTION.md and docs/reproduce.md
carry the verdicts, deviations, seeds and numbers in generated blocks, and regenerating
them from the committed reproduction/results.jsonl changes nothing. When this fails, run
`python -m refdop.reproduce.docs` (after a new sweep) and commit what it writes."""

import os
import re

import pytest

from refdop.errors import RefdopError
from refdop.reproduce import blocks, docs
from refdop.reproduce.stats import load_runs

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
RESULTS = os.path.join(ROOT, "reproduction", "results.jsonl")
NEEDS = {"README.md": {"claims", "deviations"}, "PAPER_NOTES.md": {"claims", "deviations"},
         "REPRODUCTION.md": {"claims-count", "claims-full", "deviations", "seeds"},
         os.path.join("docs", "reproduce.md"): {"seeds"}}


@pytest.fixture(scope="module")
def ctx():
    return blocks.context(load_runs(RESULTS))


def _text(name):
    with open(os.path.join(ROOT, name), encoding="utf-8") as fh:
        return fh.read()


def _block(text, name):
    return {m.group(1): m.group(2) for m in blocks.MARKED.finditer(text)}[name]


@pytest.mark.parametrize("name", sorted(NEEDS))
def test_every_block_is_what_the_committed_results_give(ctx, name):
    text = _text(name)
    assert NEEDS[name] <= set(blocks.names_in(text)), f"{name} lacks a generated block"
    fresh = docs.regenerate(name, text, ctx)
    stale = docs.stale(text, fresh)
    assert fresh == text, f"{name}: out of date: {stale}; run python -m refdop.reproduce.docs"


def test_the_three_documents_give_the_same_verdicts(ctx):
    want = [c.verdict for c in ctx.judgement]
    full = _block(_text("REPRODUCTION.md"), "claims-full").split("### The parts")[0]
    for name, block in (("README.md", "claims"), ("PAPER_NOTES.md", "claims"),
                        ("REPRODUCTION.md", "claims-full")):
        text = full if block == "claims-full" else _block(_text(name), block)
        rows = [ln for ln in text.splitlines() if ln.startswith("| ") and "**" in ln]
        got = [re.search(r"\| \*\*([a-z ]+)\*\* \|", r).group(1) for r in rows]
        assert got == want, name
    count = _block(_text("REPRODUCTION.md"), "claims-count")
    n = ctx.judgement.counts()
    assert f"{n['reproduced']} reproduced, {n['partly']} partly" in count


def test_a_changed_verdict_is_caught(ctx):
    text = _text("README.md")
    v = ctx.judgement.claims[0].verdict
    planted = text.replace(f"**{v}**", "**reproduced**" if v != "reproduced" else "**partly**",
                           1)
    assert planted != text
    assert docs.stale(planted, docs.regenerate("README.md", planted, ctx)) == ["claims"]


def test_blocks_inline_and_on_lines(ctx):
    inline = f"explored: {blocks.BEGIN.format('numbers:states-counted')}old" \
             f"{blocks.END.format('numbers:states-counted')} (Ambiguity 6)"
    out = blocks.fill(inline, ctx)
    want = blocks.states_counted(ctx)[0]  # the committed results' numbers, one line
    assert "\n" not in out and want in out and " (DOP)" in want and out.endswith("(Ambiguity 6)")
    lined = "a\n" + "\n".join(blocks.wrap("numbers:final-nav", ["x"])) + "\nb"
    out = blocks.fill(lined, ctx)
    dop_row = next(ln for ln in blocks.final(ctx, "nav") if ln.startswith("| DOP |"))
    assert out.startswith("a\n<!--") and out.endswith("-->\nb") and dop_row in out
    assert blocks.fill(out, ctx) == out  # a fixed point
    with pytest.raises(RefdopError, match="unknown generated block 'claimz'"):
        blocks.fill(blocks.BEGIN.format("claimz") + blocks.END.format("claimz"), ctx)


def test_the_command(tmp_path, capsys):
    small = tmp_path / "results.jsonl"  # nav's first three seeds: whole lines keep their digest
    with open(RESULTS, encoding="utf-8") as fh:
        small.write_text("".join(ln for ln in fh if '"task": "nav"' in ln
                                 and re.search(r'"seed": [012],', ln)))
    doc = tmp_path / "NOTES.md"
    doc.write_text("x\n" + "\n".join(blocks.wrap("claims-count", ["stale"])) + "\n")
    assert docs.main(["--results", str(small), "--check", str(doc)]) == 1
    assert "out of date: claims-count" in capsys.readouterr().out
    assert docs.main(["--results", str(small), str(doc)]) == 0
    assert "(of 6; " in doc.read_text()  # nav's six claims
    assert docs.main(["--results", str(small), "--check", str(doc)]) == 0
    assert docs.main(["--results", str(tmp_path / "none.jsonl"), str(doc)]) == 2
    assert "no such results file" in capsys.readouterr().err


def test_a_choice_on_a_reported_seed_is_marked(ctx, tmp_path):
    path = tmp_path / "choices.json"
    path.write_text('{"choices": [{"key": "lr", "value": "1", "chosen_on_seeds": [3], '
                    '"evidence": "e"}, {"key": "T", "value": "2", "chosen_on_seeds": [100], '
                    '"evidence": "f"}]}')
    c = blocks.Context(ctx.runs, ctx.judgement, blocks.read_choices(str(path)), str(path))
    text = "\n".join(blocks.seeds(c))
    assert "Chosen on these seeds: lr." in text and "| held-out |" in text
    path.write_text('{"choices": [{"key": "lr"}]}')
    with pytest.raises(RefdopError, match="not a choices file"):
        blocks.read_choices(str(path))
