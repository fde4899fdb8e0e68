"""Writes stay in --out and land only on regular files: a symbolic link planted in the
output directory is never followed (for a file written or locked), a device or a FIFO is
never replaced, and every I/O fault (a full disk, a read-only file system, a missing
permission, a directory or a device where a file goes, an empty or invalid path) is one
line and exit 2, for `refdop.run` and `refdop.reproduce` alike. The last test lists a
sandbox directory around --out before and after all of it: nothing outside changed."""

import builtins
import errno
import os
import stat

import pytest
from faulthelp import REPRO, RUN, copy, finished_repro, finished_run, one_line

from refdop.reproduce.cli import main as reproduce
from refdop.run import main as run

TINY = ["nav", "--algo", "vanilla-uct", "--iterations", "1", "--seeds", "1", "--set", "T=2",
        "--set", "eval_episodes=2", "--quiet"]
MINI = [*REPRO[:2], "--algos", "vanilla-uct", *REPRO[5:], "--workers", "1"]


@pytest.fixture
def sandbox(tmp_path):
    """tmp_path/outside holds a file and a directory that no command may touch."""
    outside = tmp_path / "outside"
    outside.mkdir()
    (outside / "precious.txt").write_text("keep me\n")
    (outside / "dir").mkdir()
    return tmp_path


def untouched(sandbox):
    assert (sandbox / "outside" / "precious.txt").read_text() == "keep me\n"
    assert os.listdir(sandbox / "outside" / "dir") == []


# --- links out of the directory ---------------------------------------------------------------
@pytest.mark.parametrize("name", [".lock", "figure.png", "results.jsonl", "manifest.json",
                                  "qnet-seed0.npz", "qnet-seed0.npz.sha256"])
def test_run_does_not_follow_a_link_out_of_its_directory(sandbox, capsys, name):
    out = sandbox / "out"
    out.mkdir()
    os.symlink(sandbox / "outside" / "precious.txt", out / name)
    assert run([*RUN, "--out", str(out)]) == 2
    one_line(capsys.readouterr().err, name, "symbolic link")
    untouched(sandbox)


@pytest.mark.parametrize("name", [".lock", "results.jsonl", "units.jsonl", "manifest.json",
                                  "REPRODUCTION.md", "checkpoints", "figures"])
def test_reproduce_does_not_follow_a_link_out_of_its_directory(sandbox, capsys, name):
    out = sandbox / "out"
    out.mkdir()
    target = sandbox / "outside" / ("dir" if name in ("checkpoints", "figures")
                                    else "precious.txt")
    os.symlink(target, out / name)
    assert reproduce([*MINI, "--out", str(out)]) == 2
    one_line(capsys.readouterr().err, name)
    untouched(sandbox)


def test_a_link_in_a_finished_sweep_is_refused_not_followed(sandbox, capsys):
    out = copy(finished_run(), sandbox / "out")
    os.remove(os.path.join(out, "figure.png"))
    os.symlink(sandbox / "outside" / "precious.txt", os.path.join(out, "figure.png"))
    assert run([*RUN, "--out", out]) == 2
    one_line(capsys.readouterr().err, "figure.png", "symbolic link")
    untouched(sandbox)


def _special(path, kind):
    if kind == "fifo":
        os.mkfifo(path)
    else:
        try:
            os.mknod(path, stat.S_IFCHR | 0o666, os.makedev(1, 7))  # a /dev/full of our own
        except PermissionError:
            pytest.skip("making a device node needs root")


@pytest.mark.parametrize("kind", ["fifo", "device"])
def test_reproduce_report_on_a_device_is_refused_and_the_device_stays(sandbox, capsys, kind):
    node = sandbox / "outside" / "full"
    _special(node, kind)
    assert reproduce([*MINI, "--out", str(sandbox / "out"), "--report", str(node)]) == 2
    one_line(capsys.readouterr().err, "full: cannot write (it is a",
             "not a regular file")
    mode = os.lstat(node).st_mode
    assert stat.S_ISFIFO(mode) if kind == "fifo" else stat.S_ISCHR(mode)
    assert not os.path.exists(sandbox / "out" / "results.jsonl")  # refused before any work


@pytest.mark.parametrize("command", ["run", "reproduce"])
def test_a_fifo_where_results_go_is_refused(sandbox, capsys, command):
    out = sandbox / "out"
    out.mkdir()
    os.mkfifo(out / "results.jsonl")
    rc = run([*TINY, "--out", str(out)]) if command == "run" else \
        reproduce([*MINI, "--out", str(out)])
    assert rc == 2
    one_line(capsys.readouterr().err, "results.jsonl: cannot", "a FIFO")


# --- directories and files where the other should be ------------------------------------------
@pytest.mark.parametrize("name", ["units.jsonl", "invocations.jsonl", "REPRODUCTION.md",
                                  "manifest.json", ".lock",
                                  "checkpoints/nav-vanilla-uct-seed0.npz"])
def test_reproduce_a_directory_where_a_file_goes_is_one_line_before_any_work(
        sandbox, capsys, name):
    out = sandbox / "out"
    (out / name).mkdir(parents=True)
    assert reproduce([*MINI, "--out", str(out)]) == 2
    one_line(capsys.readouterr().err, os.path.basename(name), "directory")
    assert not os.path.exists(out / "results.jsonl")


@pytest.mark.parametrize("name", ["figures", "checkpoints"])
def test_reproduce_a_file_where_a_directory_goes_is_one_line(sandbox, capsys, name):
    out = sandbox / "out"
    out.mkdir()
    (out / name).write_text("x")
    assert reproduce([*MINI, "--out", str(out)]) == 2
    one_line(capsys.readouterr().err, name, "directory")


@pytest.mark.parametrize("command, args, needle", [
    ("run", ["--out", ""], "--out must name a directory"),
    ("run", ["--out", "a\0b"], "NUL"),
    ("run", ["--out", "/dev/null"], "cannot write to --out '/dev/null'"),
    ("reproduce", ["--out", ""], "--out must be a path"),
    ("reproduce", ["--out", "a\0b"], "--out must be a path"),
    ("reproduce", ["--report", ""], "--report must be a path"),
    ("reproduce", ["--report", "R/"], "--report must name a file"),
    ("reproduce", ["--out", "/dev/null"], "/dev/null"),
])
def test_an_empty_or_invalid_path_is_one_line(sandbox, capsys, monkeypatch, command, args,
                                              needle):
    monkeypatch.chdir(sandbox)
    rc = run([*TINY, *args]) if command == "run" else reproduce([*MINI, "--out", "o", *args])
    assert rc == 2
    one_line(capsys.readouterr().err, needle)


def test_reproduce_report_in_a_missing_directory_is_refused_before_any_work(sandbox, capsys):
    out = sandbox / "out"
    assert reproduce([*MINI, "--out", str(out), "--report", str(sandbox / "no" / "R.md")]) == 2
    one_line(capsys.readouterr().err, "its directory does not exist")
    assert not os.path.exists(out / "results.jsonl")


# --- I/O faults: a full disk, a read-only file system, a missing permission -------------------
def _fault_writes(monkeypatch, under: str, code: int):
    """Every open for writing under `under` fails with `code` (os.open and open alike)."""
    real_os_open, real_open = os.open, builtins.open

    def bad(path):
        return os.path.abspath(os.fspath(path)).startswith(under) and not \
            os.fspath(path).endswith(".lock")

    def os_open(path, flags, *a, **k):
        if flags & (os.O_WRONLY | os.O_RDWR) and bad(path):
            raise OSError(code, os.strerror(code), os.fspath(path))
        return real_os_open(path, flags, *a, **k)

    def py_open(file, mode="r", *a, **k):
        if isinstance(file, (str, bytes, os.PathLike)) and any(c in mode for c in "wax+") \
                and bad(file):
            raise OSError(code, os.strerror(code), os.fspath(file))
        return real_open(file, mode, *a, **k)

    monkeypatch.setattr(os, "open", os_open)
    monkeypatch.setattr(builtins, "open", py_open)


@pytest.mark.parametrize("code, advice", [(errno.EROFS, "read-only"),
                                          (errno.EACCES, "not writable"),
                                          (errno.ENOSPC, "the disk is full")])
@pytest.mark.parametrize("command", ["run", "reproduce"])
def test_a_write_fault_is_one_line(sandbox, capsys, monkeypatch, command, code, advice):
    out = sandbox / "out"
    out.mkdir()
    _fault_writes(monkeypatch, str(out), code)
    rc = run([*TINY, "--out", str(out)]) if command == "run" else \
        reproduce([*MINI, "--out", str(out)])
    assert rc == 2
    one_line(capsys.readouterr().err, os.strerror(code), advice)


def test_a_full_disk_during_a_reproduction_append_is_one_line(sandbox, capsys, monkeypatch):
    out = copy(finished_repro(), sandbox / "out")
    real = os.write

    def write(fd, data):
        if os.readlink(f"/proc/self/fd/{fd}").endswith("results.jsonl"):
            real(fd, data[: len(data) // 2])
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return real(fd, data)

    before = open(os.path.join(out, "results.jsonl"), "rb").read()
    monkeypatch.setattr(os, "write", write)
    assert reproduce([*REPRO, "--seeds", "2", "--algos", "vanilla-uct", "--workers", "1",
                      "--out", out]) == 2
    one_line(capsys.readouterr().err, "results.jsonl: cannot append to", "the disk is full")
    assert open(os.path.join(out, "results.jsonl"), "rb").read() == before  # no torn line


# --- the sandbox: nothing outside --out changed ------------------------------------------------
def _listing(root) -> dict:
    out = {}
    for d, dirs, files in os.walk(root):
        for n in dirs + files:
            p = os.path.join(d, n)
            st = os.lstat(p)
            out[os.path.relpath(p, root)] = (stat.S_IFMT(st.st_mode), st.st_size,
                                             open(p, "rb").read() if stat.S_ISREG(st.st_mode)
                                             else None)
    return out


def test_no_fault_case_writes_outside_its_out(sandbox, capsys):
    node = sandbox / "outside" / "fifo"
    os.mkfifo(node)
    before = _listing(sandbox / "outside")
    for k, name in enumerate([".lock", "figure.png", "results.jsonl", "qnet-seed0.npz"]):
        out = sandbox / f"run{k}"
        out.mkdir()
        os.symlink(sandbox / "outside" / "precious.txt", out / name)
        assert run([*RUN, "--out", str(out)]) == 2
    for k, name in enumerate(["results.jsonl", "units.jsonl", "REPRODUCTION.md", "figures"]):
        out = sandbox / f"repro{k}"
        out.mkdir()
        os.symlink(sandbox / "outside" / ("dir" if name == "figures" else "precious.txt"),
                   out / name)
        assert reproduce([*MINI, "--out", str(out)]) == 2
    assert reproduce([*MINI, "--out", str(sandbox / "r"), "--report", str(node)]) == 2
    capsys.readouterr()
    assert _listing(sandbox / "outside") == before
