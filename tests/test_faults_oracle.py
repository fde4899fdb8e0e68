"""Hostile input to the oracle's command line: every case is one line on stderr, exit code 2,
no traceback, nothing written outside the directory named, nothing already written lost.

Some cases need a full or a read-only file system: they run in a user namespace with a
small tmpfs (`unshare -rm`), and are skipped where that is not allowed.
"""

from __future__ import annotations

import json
import os
import pathlib
import shutil
import subprocess
import sys

import numpy as np
import pytest

from refdop.oracle import __main__ as cli
from refdop.oracle import cases_nn, suite
from refdop.oracle import export as E

SMALL = (("td", cases_nn.td_cases),)  # a suite of three tiny cases: exports in milliseconds


def _one_line(capsys) -> str:
    err = capsys.readouterr().err
    assert "Traceback" not in err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("oracle: error: "), err
    return lines[0]


def _fails(capsys, argv: list[str], *fragments: str) -> None:
    assert cli.main(argv) == 2
    line = _one_line(capsys)
    for f in fragments:
        assert f in line, line


@pytest.fixture()
def small(monkeypatch):
    monkeypatch.setattr(E, "BUILDERS", SMALL)


@pytest.fixture()
def dirs(tmp_path, small, capsys):
    """(vectors, refdop's results) of the small suite."""
    v, r = tmp_path / "v", tmp_path / "r"
    assert cli.main(["export", str(v)]) == 0 and cli.main(["run", str(v), "--out", str(r)]) == 0
    capsys.readouterr()
    return v, r


def _edit(path: pathlib.Path, fn, redigest: bool = True) -> None:
    m = json.loads((path / "manifest.json").read_text())
    fn(m)
    if redigest and hasattr(suite, "digest"):  # keep the digest right: test the rule itself
        m["digest"] = suite.digest(m)
    (path / "manifest.json").write_text(json.dumps(m))


def _ref(m: dict, case: str = "td.mask", field: str = "y") -> dict:
    return next(c for c in m["cases"] if c["name"] == case)["outputs"][field]


# --- run and check: paths ---------------------------------------------------------------------
def test_run_refuses_a_case_name_that_climbs_out_of_out(dirs, tmp_path, capsys):
    v, _ = dirs
    _edit(v, lambda m: m["cases"][0].update(name="../../../../somewhere/case"))
    out = tmp_path / "a" / "b" / "c" / "d" / "out"
    _fails(capsys, ["run", str(v), "--out", str(out)])
    assert not (tmp_path / "a" / "somewhere").exists()


def test_run_refuses_to_write_its_results_over_the_vectors(dirs, capsys):
    v, _ = dirs
    before = (v / "manifest.json").read_bytes()
    _fails(capsys, ["run", str(v), "--out", str(v)], "refusing")
    assert (v / "manifest.json").read_bytes() == before


@pytest.mark.parametrize("how", ["relative", "absolute", "symlink"])
def test_check_refuses_result_files_outside_the_results(dirs, tmp_path, capsys, how):
    v, r = dirs
    outside = tmp_path / "outside.npy"
    shutil.copy(r / "td.mask" / "outputs" / "y.npy", outside)  # the right answer, elsewhere
    if how == "symlink":
        (r / "td.mask" / "outputs" / "y.npy").unlink()
        (r / "td.mask" / "outputs" / "y.npy").symlink_to(outside)
    else:
        name = "../outside.npy" if how == "relative" else str(outside)
        _edit(r, lambda m: _ref(m).update(file=name), redigest=False)
    _fails(capsys, ["check", str(v), "--results", str(r)])


def test_a_loosened_tolerance_is_a_changed_golden(dirs, capsys):
    v, r = dirs
    _edit(v, lambda m: _ref(m).update(tolerance={"kind": "close", "atol": 1.0, "rtol": 1.0}),
          redigest=False)
    path = r / "td.mask" / "outputs" / "y.npy"
    np.save(path, np.load(path) + 0.5)
    _edit(r, lambda m: _ref(m).pop("sha256", None), redigest=False)
    _fails(capsys, ["check", str(v), "--results", str(r)], "digest")


@pytest.mark.parametrize("tol", [{"kind": "close", "rtol": 1e-9},
                                 {"kind": "close", "atol": "1e-9", "rtol": 1e-9}])
def test_a_malformed_tolerance(dirs, capsys, tol):
    v, r = dirs
    _edit(v, lambda m: _ref(m).update(tolerance=tol))
    _fails(capsys, ["check", str(v), "--results", str(r)], "atol")


# --- check: result arrays ---------------------------------------------------------------------
def _replace_result(r: pathlib.Path, write) -> None:
    path = r / "td.mask" / "outputs" / "y.npy"
    path.unlink()
    write(path)
    _edit(r, lambda m: [ref.pop(k, None) for c in m["cases"] for ref in c["outputs"].values()
                        for k in ("sha256", "dtype", "shape")], redigest=False)


@pytest.mark.parametrize("kind", ["npz", "string", "complex", "huge_header"])
def test_check_refuses_result_arrays_that_are_not_plain_numbers(dirs, capsys, kind):
    v, r = dirs
    want = np.load(r / "td.mask" / "outputs" / "y.npy")

    def write(path):
        if kind == "npz":
            with open(path, "wb") as f:
                np.savez(f, y=want)
        elif kind == "string":
            np.save(path, want.astype(str))
        elif kind == "complex":
            np.save(path, want.astype(complex))
        else:
            with open(path, "wb") as f:
                np.lib.format.write_array_header_1_0(f, {"descr": "<f8", "fortran_order": False,
                                                         "shape": (10**12,)})
                f.write(want.tobytes())

    _replace_result(r, write)
    _fails(capsys, ["check", str(v), "--results", str(r)])


def test_check_reads_no_more_of_a_6_gb_sparse_file_than_its_header(dirs, tmp_path):
    v, r = dirs
    _replace_result(r, lambda p: subprocess.run(["truncate", "-s", "6G", str(p)], check=True))
    code = ("import resource, sys\n"
            "resource.setrlimit(resource.RLIMIT_AS, (2 * 2**30, 2 * 2**30))\n"
            "from refdop.oracle.__main__ import main\n"
            f"sys.exit(main(['check', {str(v)!r}, '--results', {str(r)!r}]))\n")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       timeout=120)
    lines = p.stderr.strip().splitlines()
    assert p.returncode == 2 and len(lines) == 1 and "Traceback" not in p.stderr, p.stderr[-400:]


# --- export: where it writes ------------------------------------------------------------------
@pytest.mark.parametrize("target", ["/dev/null", "/dev/full"])
def test_export_to_a_device(small, capsys, target):
    _fails(capsys, ["export", target], target)


def test_export_with_dev_full_as_the_manifest(small, tmp_path, capsys):
    d = tmp_path / "v"
    d.mkdir()
    (d / "manifest.json").symlink_to("/dev/full")
    _fails(capsys, ["export", str(d)], "manifest.json")


def test_export_with_an_empty_directory_name(small, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    _fails(capsys, ["export", ""])
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("seed", ["-1", str(2**63)])
def test_export_seeds_are_non_negative_and_below_2_to_the_63(small, tmp_path, capsys, seed):
    _fails(capsys, ["export", str(tmp_path / "v"), "--seed", seed], "2**63")
    assert not (tmp_path / "v").exists()


def test_bands_to_dev_null_fails_before_running(capsys):
    _fails(capsys, ["bands", "--seeds", "2", "--samples", "10", "--out", "/dev/null",
                    "--set", "iterations=1", "--set", "T=1", "--set", "eval_episodes=1",
                    "--set", "H=1", "--set", "M=1"], "/dev/null")


@pytest.mark.parametrize("first", [str(2**63 - 1)])  # the last seed would be 2**63
def test_bands_seeds_are_checked_before_running(tmp_path, capsys, first):
    _fails(capsys, ["bands", "--seeds", "2", "--samples", "10", "--first-seed", first, "--out",
                    str(tmp_path / "b"), "--set", "iterations=1", "--set", "T=1", "--set",
                    "eval_episodes=1", "--set", "H=1", "--set", "M=1"], "seed")
    assert not (tmp_path / "b").exists()


@pytest.mark.parametrize("argv", [[], ["frobnicate"], ["export"], ["export", "d", "--seed", "x"],
                                  ["run", "d"], ["check"], ["bands", "--task", "pong"],
                                  ["bands", "--seeds", "many"], ["schema", "--bogus"]])
def test_argument_errors_are_one_line(capsys, argv):
    _fails(capsys, argv, "(see --help)")


# --- export on a full and on a read-only file system ------------------------------------------
UNSHARE = shutil.which("unshare")
SCRIPT = r'''
import contextlib, io, json, pathlib, sys
from refdop.oracle import cases_nn, export as E
from refdop.oracle.__main__ import main
root, mode = pathlib.Path(sys.argv[1]), sys.argv[2]
def call(argv):
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        rc = main(argv)
    return rc, err.getvalue()
E.BUILDERS = (("td", cases_nn.td_cases),)
assert call(["export", str(root / "v")])[0] == 0          # a suite is there first
snap = {str(p): p.read_bytes() for p in (root / "v").rglob("*") if p.is_file()}
if mode == "full":
    E.BUILDERS = (("nn", cases_nn.build),)                  # about a megabyte: no room for it
    rc, err = call(["export", str(root / "v")])
else:
    import subprocess
    subprocess.run(["mount", "-o", "remount,ro", str(root)], check=True)
    rc, err = call(["export", str(root / "v")])
    rc2, err2 = call(["export", str(root / "new")])
    rc, err = max(rc, rc2), err + err2
after = {str(p): p.read_bytes() for p in (root / "v").rglob("*") if p.is_file()}
print(json.dumps({"rc": rc, "err": err, "intact": snap == after}))
'''


def _in_namespace(tmp_path: pathlib.Path, mode: str) -> dict:
    if UNSHARE is None or subprocess.run([UNSHARE, "-rm", "true"],
                                         capture_output=True).returncode != 0:
        pytest.skip("needs unshare -rm (user and mount namespaces)")
    mnt = tmp_path / "mnt"
    mnt.mkdir()
    cmd = (f"mount -t tmpfs -o size=256k none {mnt} && exec {sys.executable} -c "
           f"\"$0\" {mnt} {mode}")
    p = subprocess.run([UNSHARE, "-rm", "sh", "-c", cmd, SCRIPT], capture_output=True,
                       text=True, timeout=300, env={**os.environ, "PYTHONDONTWRITEBYTECODE": "1"})
    assert p.returncode == 0 and p.stdout.strip(), p.stderr[-800:]
    return json.loads(p.stdout.strip().splitlines()[-1])


@pytest.mark.parametrize("mode", ["full", "read-only"])
def test_export_on_a_full_or_read_only_file_system(tmp_path, mode):
    out = _in_namespace(tmp_path, mode)
    lines = out["err"].strip().splitlines()
    assert out["rc"] == 2 and "Traceback" not in out["err"] and out["intact"], out
    assert all(ln.startswith("oracle: error: ") for ln in lines) and len(lines) == (
        1 if mode == "full" else 2), lines
