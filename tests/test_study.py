"""The readings studies: benchmarks/study_readings.py on a 2-seed, 2-iteration, 2-row grid
(benchmark-marked), and benchmarks/study.py's learning study on a 2-seed, 1-iteration,
2-row grid per task, with its report (in the suite)."""

import json
import os
import subprocess
import sys

import pytest

HERE = os.path.dirname(__file__)
sys.path.insert(0, os.path.join(HERE, "..", "benchmarks"))

import study  # noqa: E402
import study_readings  # noqa: E402

from refdop import algorithms  # noqa: E402

TASKS = ("nav", "fetch", "handover")
ROWS = "default,eps_A=0"
# Tiny runs: the grid is what is tested, not the numbers (no budget curve either).
TINY = ["--set", "T=2", "--set", "eval_episodes=2", "--set", "eval_horizon=3",
        "--set", "eval_descents=1", "--set", "eval_budgets=", "--set", "passes=1"]


@pytest.mark.benchmark
def test_study_writes_its_report_and_resumes(tmp_path, capsys):
    md = tmp_path / "readings.md"
    args = ["--seeds", "2", "--iterations", "2", "--rows", "default;eval_descents=1",
            "--out", str(tmp_path / "rows"), "--md", str(md)]
    assert study_readings.main(args) == 0
    text = md.read_text()
    assert "| default |" in text and "| eval_descents=1 |" in text
    assert (tmp_path / "readings.png").exists()
    rows = (tmp_path / "rows" / "rows.jsonl").read_text().splitlines()
    assert len(rows) == 2
    assert study_readings.main(args) == 0  # resumes: nothing recomputed
    assert (tmp_path / "rows" / "rows.jsonl").read_text().splitlines() == rows
    assert study_readings.main(["--rows", "nonsense", "--out", str(tmp_path)]) == 2


def _report(out, task: str, doc) -> str:
    assert study.main(["report", "--task", task, "--seeds", "0-1", "--out", str(out),
                       "--doc", str(doc)]) == 0
    return doc.read_text()


@pytest.fixture(scope="module")
def learned(tmp_path_factory):
    """The learning study run once per task: (its output directory, {task: doc})."""
    out = tmp_path_factory.mktemp("study")
    docs = {task: out / f"study-learning-{task}.md" for task in TASKS}

    def command(task):
        return [sys.executable, study.__file__, "learning", "--task", task, "--seeds", "0-1",
                "--iterations", "1", "--rows", ROWS, "--workers", "1", "--out", str(out),
                "--doc", str(docs[task]), *TINY]

    # one process per task, side by side: a row's reproduction holds signal handlers, so
    # the tasks cannot share a process as threads
    procs = [subprocess.Popen(command(task), stdout=subprocess.DEVNULL,
                              stderr=subprocess.PIPE, text=True) for task in TASKS]
    errors = [p.communicate()[1] for p in procs]
    assert [p.returncode for p in procs] == [0] * len(TASKS), errors
    return out, docs


@pytest.mark.parametrize("task", TASKS)
def test_learning_study_reports_every_row_and_algorithm(learned, task):
    text = learned[1][task].read_text()
    for algo in study.study_algos("learning", task):
        assert f"| default | {algorithms.label(algo)} | 2 |" in text
    assert "| eps_A=0 | DOP | 2 |" in text
    assert "| eps_A=0 | vanilla-UCT |" not in text  # a DOP row runs DOP only
    assert "`T=30`" in text.split("Not run")[1]  # rows that did not run are named
    assert ("## The targets" in text) == (task in study.TARGETS)


def test_the_report_reads_its_numbers_from_the_results(learned, tmp_path):
    out, _ = learned
    rows = out / "learning-fetch-0-1"
    default = rows / "default" / "results.jsonl"
    lines = [json.loads(x) for x in default.read_text().splitlines()]
    saved = default.read_text(), (rows / "eps_A=0" / "results.jsonl").read_text()
    try:
        for r in lines:  # plant a reward no run gives
            if r["algo"] == "dop":
                r["metrics"]["reward"] = 99.0
        default.write_text("".join(json.dumps(r) + "\n" for r in lines))
        os.remove(rows / "eps_A=0" / "results.jsonl")
        text = _report(out, "fetch", tmp_path / "doc.md")
    finally:
        default.write_text(saved[0])
        (rows / "eps_A=0" / "results.jsonl").write_text(saved[1])
    assert "| default | DOP | 2 | 99.00 ± 0.00 |" in text
    assert "| eps_A=0 |" not in text and "`eps_A=0`" in text.split("Not run")[1]


def test_the_report_keeps_the_prose_around_it(learned, tmp_path):
    out, _ = learned
    doc = tmp_path / "doc.md"
    first = _report(out, "handover", doc)
    prose = "# The learning study on handover\n\n## What it says\n\nA reader's words.\n\n"
    doc.write_text(prose + first.split("\n\n", 1)[1] + "\nAfter the block.\n")
    again = _report(out, "handover", doc)
    assert again.startswith(prose) and again.endswith("After the block.\n")
    assert again.count(study.BEGIN) == 1 and "| default | Q-CP | 2 |" in again


def test_an_unknown_row_is_refused(tmp_path):
    with pytest.raises(SystemExit) as e:
        study.main(["report", "--task", "nav", "--rows", "nonsense", "--out", str(tmp_path),
                    "--doc", str(tmp_path / "doc.md")])
    assert e.value.code == 2
