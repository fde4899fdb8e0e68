"""Faults of the output directory: one sweep per directory, tamper-evident results and
checkpoints, and every I/O fault in one line (a full disk, a directory where a file
should be, a read-only file, leftover temporary files)."""

import errno
import json
import os

import numpy as np
import pytest

from refdop.nn.checkpoint import load_checkpoint
from refdop.run import main

TINY = ["--iterations", "2", "--seeds", "2", "--set", "T=2", "--set", "eval_episodes=4", "--quiet"]


def rows(path):
    with open(path, encoding="utf-8") as fh:
        return [json.loads(ln) for ln in fh if ln.strip()]


def without_timing(path):
    return [{k: v for k, v in r.items() if k != "timing"} for r in rows(path)]


def one_line_error(capsys, *needles):
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err, err
    for n in needles:
        assert n in err, err
    return err


@pytest.fixture
def finished(tmp_path, capsys):
    """A finished nav sweep (DOP, 2 seeds, 2 iterations) and the arguments that made it."""
    out = tmp_path / "run"
    args = ["nav", *TINY, "--out", str(out)]
    assert main(args) == 0
    capsys.readouterr()
    return out, args


# --- one directory, one sweep ----------------------------------------------------------------
@pytest.mark.benchmark
def test_another_task_into_the_directory_is_refused_and_overwrites_nothing(finished, capsys):
    out, _ = finished
    before = {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()}
    assert main(["fetch", *TINY, "--out", str(out)]) == 2
    one_line_error(capsys, "holds a nav sweep", "fetch")
    assert {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()} == before


@pytest.mark.benchmark
def test_another_config_with_another_seed_is_refused(tmp_path, capsys):
    out = tmp_path / "run"
    base = ["nav", "--iterations", "1", "--seeds", "1", "--set", "T=2", "--quiet",
            "--out", str(out)]
    assert main([*base, "--set", "H=3"]) == 0
    before = (out / "results.jsonl").read_bytes()
    assert main([*base, "--seed", "5"]) == 2  # the default H=4, and a seed not there yet
    one_line_error(capsys, "another config (H: 3 vs 4)")
    assert (out / "results.jsonl").read_bytes() == before


@pytest.mark.benchmark
def test_more_seeds_and_algorithms_join_the_same_sweep(finished):
    out, args = finished
    assert main([*args, "--seed", "2", "--algo", "dop,vanilla-uct"]) == 0
    got = {(r["algo"], r["seed"]) for r in rows(out / "results.jsonl")}
    assert got == {("dop", 0), ("dop", 1), ("dop", 2), ("dop", 3), ("vanilla-uct", 2),
                   ("vanilla-uct", 3)}


@pytest.mark.benchmark
def test_an_edited_manifest_is_refused(finished, capsys):
    out, args = finished
    m = json.loads((out / "manifest.json").read_text())
    m["config"]["H"] = 5
    (out / "manifest.json").write_text(json.dumps(m))
    assert main(args) == 2
    one_line_error(capsys, "manifest.json: does not match its digest")


def test_sweep_files_without_a_manifest_are_not_overwritten(tmp_path, capsys):
    out = tmp_path / "run"
    out.mkdir()
    (out / "qnet-seed0.npz").write_bytes(b"someone else's")
    assert main(["nav", *TINY, "--out", str(out)]) == 2
    one_line_error(capsys, "holds qnet-seed0.npz but no manifest.json")
    assert (out / "qnet-seed0.npz").read_bytes() == b"someone else's"


# --- tamper-evident results ------------------------------------------------------------------
def _flip_low_bit(x: float) -> float:
    return float((np.array(x).view(np.int64) ^ 1).view(np.float64))


def _edit_line(path, lineno, edit):
    lines = path.read_text().splitlines(keepends=True)
    row = json.loads(lines[lineno - 1])
    edit(row)
    lines[lineno - 1] = json.dumps(row, sort_keys=True) + "\n"
    path.write_text("".join(lines))


@pytest.mark.benchmark
@pytest.mark.parametrize("edit", [
    lambda r: r["metrics"].__setitem__("reward", r["metrics"]["reward"] + 5),
    lambda r: r["metrics"]["episode_rewards"].__setitem__(0, _flip_low_bit(
        r["metrics"]["episode_rewards"][0])),
], ids=["reward+5", "bit-flip"])
def test_an_edited_line_of_a_finished_run_is_reported(finished, capsys, edit):
    out, args = finished
    _edit_line(out / "results.jsonl", 3, edit)
    assert main(args) == 2
    one_line_error(capsys, f"{out / 'results.jsonl'}:3: the line does not match its digest")


@pytest.mark.benchmark
def test_identical_runs_write_identical_digests(finished, tmp_path):
    out, args = finished
    again = tmp_path / "again"
    assert main([*args[:-1], str(again)]) == 0
    digests = [r["digest"] for r in rows(out / "results.jsonl")]
    assert digests == [r["digest"] for r in rows(again / "results.jsonl")]
    assert len(set(digests)) == len(digests)


@pytest.mark.benchmark
@pytest.mark.parametrize("damage", [
    lambda b: b[:1000] + bytes(x ^ 0xFF for x in b[1000:1010]) + b[1010:],
    lambda b: b[: len(b) // 2],
    lambda b: b[:-1] + bytes([b[-1] ^ 1]),
], ids=["flipped", "truncated", "last-bit"])
def test_a_damaged_checkpoint_of_a_finished_run_is_recomputed(finished, capsys, damage):
    out, args = finished
    ckpt = out / "qnet-seed1.npz"
    good, _, _ = load_checkpoint(ckpt)
    ckpt.write_bytes(damage(ckpt.read_bytes()))
    before = without_timing(out / "results.jsonl")
    assert main(args) == 0
    err = capsys.readouterr().err
    assert "qnet-seed1.npz: it does not match the digest recorded" in err
    assert "recomputing it from seed 1" in err and "Traceback" not in err
    again, _, _ = load_checkpoint(ckpt)
    for k, v in good.params.items():
        np.testing.assert_array_equal(again.params[k], v)
    assert without_timing(out / "results.jsonl") == before


@pytest.mark.benchmark
def test_a_checkpoint_without_its_digest_is_recomputed(finished, capsys):
    out, args = finished
    (out / "qnet-seed0.npz.sha256").unlink()
    os.utime(out / "qnet-seed0.npz", (0, 0))
    assert main(args) == 0
    assert "qnet-seed0.npz: its digest file is missing" in capsys.readouterr().err
    assert (out / "qnet-seed0.npz.sha256").exists()
    assert os.stat(out / "qnet-seed0.npz").st_mtime > 0  # written again


# --- I/O faults, one line each ---------------------------------------------------------------
def _enospc_on_append(monkeypatch, after: int):
    """Let `after` appends to results.jsonl through, then write half a line and fail, as a
    disk that fills up does."""
    real = os.write
    seen = {"n": 0}

    def write(fd, data):
        if os.readlink(f"/proc/self/fd/{fd}").endswith("results.jsonl"):
            seen["n"] += 1
            if seen["n"] > after:
                real(fd, data[: len(data) // 2])
                raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return real(fd, data)

    monkeypatch.setattr(os, "write", write)


@pytest.mark.benchmark
@pytest.mark.skipif(not os.path.isdir("/proc/self/fd"), reason="needs /proc")
def test_a_full_disk_during_the_append_is_one_line_and_leaves_no_torn_line(
        tmp_path, capsys, monkeypatch):
    ref, part = tmp_path / "ref", tmp_path / "part"
    assert main(["nav", *TINY, "--out", str(ref)]) == 0
    _enospc_on_append(monkeypatch, after=2)
    capsys.readouterr()
    assert main(["nav", *TINY, "--out", str(part)]) == 2
    one_line_error(capsys, "results.jsonl: cannot append to (No space left on device)",
                   "the disk is full")
    text = (part / "results.jsonl").read_text()
    assert text.endswith("\n") and len(rows(part / "results.jsonl")) == 2
    monkeypatch.undo()
    assert main(["nav", *TINY, "--out", str(part)]) == 0
    assert without_timing(part / "results.jsonl") == without_timing(ref / "results.jsonl")


@pytest.mark.parametrize("name", ["figure.png", ".lock", "results.jsonl", "qnet-seed1.npz"])
def test_a_directory_where_a_file_should_be_is_one_line(tmp_path, capsys, name):
    out = tmp_path / "run"
    (out / name).mkdir(parents=True)
    assert main(["nav", *TINY, "--out", str(out)]) == 2
    one_line_error(capsys, f"{name}: cannot", "it is a directory")


@pytest.mark.benchmark
def test_a_read_only_results_file_is_one_line(finished, capsys, monkeypatch):
    out, args = finished
    results = str(out / "results.jsonl")
    os.chmod(results, 0o444)
    if os.geteuid() == 0:  # root writes read-only files anyway: refuse as the kernel would
        real = os.open

        def ro_open(path, flags, *a, **k):
            if os.fspath(path) == results and flags & (os.O_WRONLY | os.O_RDWR):
                raise PermissionError(errno.EACCES, os.strerror(errno.EACCES), path)
            return real(path, flags, *a, **k)

        monkeypatch.setattr(os, "open", ro_open)
    assert main([*args, "--seed", "4"]) == 2
    one_line_error(capsys, "results.jsonl: cannot append to (Permission denied)",
                   "not writable")


@pytest.mark.benchmark
def test_temporary_files_of_a_killed_write_are_removed(finished, capsys):
    out, args = finished
    for name in ("qnet-seed0.npz.tmp4242", "manifest.json.tmp7", "qnet-seed1.npz.sha256.tmp9"):
        (out / name).write_bytes(b"")  # as a SIGKILL during the save leaves them
    assert main(args) == 0
    assert "removed 3 temporary file(s)" in capsys.readouterr().err
    assert not [p.name for p in out.iterdir() if ".tmp" in p.name]
