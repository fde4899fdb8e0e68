"""The readings study (benchmarks/study_readings.py) on a 2-seed, 2-iteration, 2-row grid."""

import os
import sys

import pytest

HERE = os.path.dirname(__file__)
sys.path.insert(0, os.path.join(HERE, "..", "benchmarks"))

import study_readings  # noqa: E402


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
