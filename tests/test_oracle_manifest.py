"""The manifests' JSON Schema and the strict reading of both kinds, the digest, the
provenance record, and the console script."""

from __future__ import annotations

import json
import pathlib
import subprocess
import tomllib

import numpy as np
import pytest

from refdop.oracle import __main__ as cli
from refdop.oracle import cases_nn, cases_select, schema, suite
from refdop.oracle.export import provenance, run, solve

ROOT = pathlib.Path(__file__).resolve().parents[1]


def small_suite(root: pathlib.Path) -> pathlib.Path:
    """A suite of the td cases and one eq2 case (fast), written like `export` writes one."""
    rng = np.random.default_rng(0)
    cases = cases_nn.td_cases(rng) + cases_select.eq2_cases(rng)[:1]
    for c in cases:
        c.outputs = solve(c)
    suite.write_vectors(root, cases, {"refdop_version": "test", "command": "test", "config": {
        "seed": 0, "stages": sorted({c.stage for c in cases})}}, {})
    return root


@pytest.fixture()
def dirs(tmp_path):
    v = small_suite(tmp_path / "v")
    r = tmp_path / "r"
    run(v, r)
    return v, r


def _edit(path: pathlib.Path, fn, redigest: bool = False) -> None:
    m = json.loads((path / suite.MANIFEST).read_text())
    fn(m)
    if redigest:
        m["digest"] = suite.digest(m)
    (path / suite.MANIFEST).write_text(json.dumps(m))


def _err(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("oracle: error: "), err
    return err[0]


def test_the_committed_schema_is_the_generated_one():
    assert (ROOT / "docs" / "spec" / "manifest.schema.json").read_text() == schema.schema_text()


def test_both_kinds_pass_the_schema(dirs, capsys):
    v, r = dirs
    for d in dirs:
        assert schema.validate(json.loads((d / suite.MANIFEST).read_text())) is None
    assert cli.main(["check", str(v), "--results", str(r)]) == 0
    assert "4/4 cases pass" in capsys.readouterr().out


def _case(m, name):
    return next(c for c in m["cases"] if c["name"] == name)


RESULTS_FAULTS = {
    "vectors as results": (lambda m: m.update(kind="vectors"), "kind must be 'results'"),
    "kind bands": (lambda m: m.update(kind="bands"), "must be one of \"vectors\", \"results\""),
    "no implementation": (lambda m: m.pop("implementation"),
                          "lacks the required field 'implementation'"),
    "empty implementation": (lambda m: m.update(implementation=""), "non-empty string"),
    "unknown top-level field": (lambda m: m.update(extra=1), "unknown field 'extra'"),
    "unknown case": (lambda m: m["cases"].append({"name": "td.nope", "outputs": {}}),
                     "case 'td.nope' is not in the vectors"),
    "unknown output": (lambda m: m["cases"][0]["outputs"].update(z={"file": "z.npy"}),
                       "'z' is not one of its outputs"),
    "duplicate case": (lambda m: m["cases"].append(m["cases"][0]), "appears more than once"),
    "case name with a path": (lambda m: m["cases"][0].update(name="../td.mask"),
                              "is not a name of letters"),
    "absolute file": (lambda m: m["cases"][0]["outputs"]["y"].update(file="/etc/passwd.npy"),
                      "relative path inside"),
    "tolerance in results": (lambda m: m["cases"][0]["outputs"]["y"].update(
        tolerance={"kind": "exact"}), "unknown field 'tolerance'"),
    "old schema version": (lambda m: m.update(schema_version=1), "must be 2, got 1"),
    "cases not a list": (lambda m: m.update(cases={}), "cases must be array"),
}


@pytest.mark.parametrize("fault", sorted(RESULTS_FAULTS))
def test_a_malformed_results_manifest_is_an_error(dirs, capsys, fault):
    v, r = dirs
    fn, msg = RESULTS_FAULTS[fault]
    _edit(r, fn)
    assert cli.main(["check", str(v), "--results", str(r)]) == 2
    assert msg in _err(capsys)


def _tol(m, **tol):
    _case(m, "td.mask")["outputs"]["y"]["tolerance"] = tol


VECTORS_FAULTS = {
    "close without atol": (lambda m: _tol(m, kind="close", rtol=1e-9),
                           "lacks the required field 'atol'"),
    "atol a string": (lambda m: _tol(m, kind="close", atol="1e-9", rtol=1e-9),
                      "atol must be number, got string"),
    "negative rtol": (lambda m: _tol(m, kind="close", atol=0.0, rtol=-1.0), "must be >= 0"),
    "exact with atol": (lambda m: _tol(m, kind="exact", atol=1.0), "only 1 allowed"),
    "unknown tolerance kind": (lambda m: _tol(m, kind="ulp"), "must be one of"),
    "no digest": (lambda m: m.pop("digest"), "lacks the required field 'digest'"),
    "stage unlike the name": (lambda m: _case(m, "td.mask").update(stage="adam"),
                              "stage differs from its name"),
    "seed out of range": (lambda m: m["config"].update(seed=2**63), "must be <= "),
    "no bitwise flag": (lambda m: _case(m, "td.mask")["outputs"]["y"].pop("bitwise"),
                        "lacks the required field 'bitwise'"),
}


@pytest.mark.parametrize("fault", sorted(VECTORS_FAULTS))
def test_a_malformed_vectors_manifest_is_an_error(dirs, capsys, fault):
    v, r = dirs
    fn, msg = VECTORS_FAULTS[fault]
    _edit(v, fn, redigest=fault != "no digest")
    assert cli.main(["check", str(v), "--results", str(r)]) == 2
    assert msg in _err(capsys)


def test_json_that_python_accepts_but_json_does_not(dirs, capsys, tmp_path):
    v, r = dirs
    text = (r / suite.MANIFEST).read_text()
    for bad in (text.replace('"schema_version": 2', '"schema_version": NaN'),
                "[" * 100_000 + "]" * 100_000):
        (r / suite.MANIFEST).write_text(bad)
        assert cli.main(["check", str(v), "--results", str(r)]) == 2
        assert "not valid JSON" in _err(capsys)


def test_another_validator_agrees():
    js = pytest.importorskip("jsonschema")
    js.Draft202012Validator.check_schema(schema.MANIFEST_SCHEMA)
    v = small_suite(pathlib.Path(__import__("tempfile").mkdtemp()))
    m = json.loads((v / suite.MANIFEST).read_text())
    js.validate(m, schema.MANIFEST_SCHEMA)
    _tol(m, kind="close", rtol=1e-9)
    with pytest.raises(js.ValidationError):
        js.validate(m, schema.MANIFEST_SCHEMA)


def _git(repo: pathlib.Path, *args: str) -> None:
    subprocess.run(["git", "-c", "user.name=t", "-c", "user.email=t@t", *args], cwd=repo,
                   check=True, capture_output=True)


def test_provenance_records_the_tree_at_export_time(tmp_path):
    repo = tmp_path / "code"
    (repo / "vectors").mkdir(parents=True)
    (repo / "a.py").write_text("1\n")
    (repo / "vectors" / "x.npy").write_text("old\n")
    _git(repo, "init", "-q")
    _git(repo, "add", ".")
    _git(repo, "commit", "-qm", "c")
    head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=repo, capture_output=True,
                          text=True).stdout.strip()
    p = provenance(repo / "vectors", repo)
    assert (p["git_commit"], p["git_dirty"], p["dirty_paths"]) == (head, False, [])
    (repo / "vectors" / "x.npy").write_text("new\n")  # the export's own output: not dirt
    assert provenance(repo / "vectors", repo)["git_dirty"] is False
    (repo / "a.py").write_text("2\n")
    p = provenance(repo / "vectors", repo)
    assert p["git_dirty"] is True and p["dirty_paths"] == ["a.py"]
    # code that is not the top of its own checkout (a package installed inside another
    # project's repository) records no commit rather than the other project's
    (repo / "pkg").mkdir()
    assert provenance(tmp_path / "out", repo / "pkg")["git_commit"] is None


def test_the_console_script_is_the_module_cli():
    scripts = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["scripts"]
    module, func = scripts["refdop-oracle"].split(":")
    assert module == "refdop.oracle.__main__" and getattr(cli, func) is cli.main


def test_the_schema_command(tmp_path, capsys):
    assert cli.main(["schema"]) == 0
    assert json.loads(capsys.readouterr().out) == schema.MANIFEST_SCHEMA
    assert cli.main(["schema", "--out", str(tmp_path / "s.json")]) == 0
    assert (tmp_path / "s.json").read_text() == schema.schema_text()
    assert cli.main(["schema", "--out", "/dev/null"]) == 2
    assert "not a regular file" in _err(capsys)
