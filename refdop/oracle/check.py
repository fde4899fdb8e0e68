"""`oracle check`: compare another implementation's outputs with the vectors.

Per output field (docs/oracle.md, "Tolerances"):

    exact:  same shape, and every element equal (bools may come as 0/1 integers)
    close:  same shape; NaN where the vector has NaN, the same infinities, and
            |got - want| <= atol + rtol |want| at every finite element

A case passes when every required field passes; a case absent from the results is
MISSING. The results manifest is strict (suite.read_manifest): a wrong kind, a missing
implementation, a case or an output field the vectors do not have, a file outside the
results directory, an array that is not a plain .npy of bool, integers or floats:
each is an OracleError (exit 2), never a silent pass. Numbers are compared as numbers.
"""

from __future__ import annotations

import fnmatch
import math
from dataclasses import dataclass

import numpy as np

from refdop.oracle import files, suite
from refdop.oracle.suite import OracleError


@dataclass
class FieldResult:
    field: str
    ok: bool
    max_abs: float
    max_rel: float | None  # over the elements whose expected value is finite and non-zero
    tolerance: dict
    note: str = ""
    used: float = 0.0  # max |got - want| / (atol + rtol |want|): > 1 fails; inf if exact differs


@dataclass
class CaseResult:
    name: str
    status: str  # PASS, FAIL, MISSING
    fields: list[FieldResult]

    @property
    def worst(self) -> FieldResult | None:
        bad = [f for f in self.fields if not f.ok]
        pool = bad or self.fields
        return max(pool, key=lambda f: (f.used, f.max_abs)) if pool else None


def _tol_text(tol: dict) -> str:
    return "exact" if tol["kind"] == "exact" else f"atol {tol['atol']:.0e} rtol {tol['rtol']:.0e}"


def _first_bad(bad: np.ndarray, got: np.ndarray, want: np.ndarray) -> str:
    idx = np.unravel_index(int(np.flatnonzero(bad)[0]), bad.shape) if bad.ndim else ()
    return (f"{int(bad.sum())} element(s) differ; first at {list(map(int, idx))}: got "
            f"{got[idx]!r}, want {want[idx]!r}")


def _max_rel(diff: np.ndarray, want: np.ndarray) -> float | None:
    """max |got - want| / |want| where want is finite and non-zero (None where no such
    element differs: a relative error of an expected 0 means nothing)."""
    w = want.astype(np.float64)
    with np.errstate(invalid="ignore"):
        m = np.isfinite(w) & (w != 0) & (diff > 0)
    return float((diff[m] / np.abs(w[m])).max()) if m.any() else None


def _failed(name: str, tol: dict, note: str) -> FieldResult:
    return FieldResult(name, False, math.inf, None, tol, note, math.inf)


def compare_field(name: str, got: np.ndarray, want: np.ndarray, tol: dict) -> FieldResult:
    """One output field against its vector (module docstring)."""
    if got.shape != want.shape:
        return _failed(name, tol, f"shape {list(got.shape)}, want {list(want.shape)}")
    if tol["kind"] == "exact":
        return _compare_exact(name, got, want, tol)
    if got.dtype.kind not in "fiu":
        return _failed(name, tol, f"dtype {got.dtype}, want a float dtype")
    g, w = got.astype(np.float64), want.astype(np.float64)
    fin = np.isfinite(w)
    special_bad = ~fin & ~((np.isnan(w) & np.isnan(g)) | (g == w))
    with np.errstate(invalid="ignore"):
        diff = np.where(fin, np.abs(g - w), 0.0)
        diff = np.where(fin & ~np.isfinite(g), np.inf, diff)
    budget = tol["atol"] + tol["rtol"] * np.abs(np.where(fin, w, 0.0))
    bad = special_bad | (diff > budget)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        used = np.where(diff > 0, diff / budget, 0.0)
    used = np.where(special_bad, np.inf, used)
    return FieldResult(name, not bad.any(), float(diff.max()) if diff.size else 0.0,
                       _max_rel(diff, w), tol, _first_bad(bad, got, want) if bad.any() else "",
                       float(used.max()) if used.size else 0.0)


def _compare_exact(name: str, got: np.ndarray, want: np.ndarray, tol: dict) -> FieldResult:
    if want.dtype.kind == "b":
        if got.dtype.kind not in "biu" or (got.size and not np.isin(got, (0, 1)).all()):
            return _failed(name, tol, f"dtype {got.dtype}, want bool (or 0/1 integers)")
        g, w = got.astype(bool), want
    elif want.dtype.kind in "iu":
        if got.dtype.kind not in "biu":
            return _failed(name, tol, f"dtype {got.dtype}, want an integer dtype")
        g, w = got.astype(np.int64), want.astype(np.int64)
    else:
        g, w = got.astype(np.float64), want.astype(np.float64)
    bad = ~((g == w) | (np.isnan(w) & np.isnan(g) if w.dtype.kind == "f" else False))
    with np.errstate(invalid="ignore"):
        diff = np.where(bad, np.abs(g.astype(np.float64) - w.astype(np.float64)), 0.0)
    diff = np.where(bad & np.isnan(diff), np.inf, diff)
    return FieldResult(name, not bad.any(), float(diff.max()) if diff.size else 0.0,
                       _max_rel(diff, w), tol, _first_bad(bad, got, want) if bad.any() else "",
                       math.inf if bad.any() else 0.0)


def selected(name: str, stage: str, patterns: list[str] | None) -> bool:
    """A case is selected when a pattern matches its name or its stage (fnmatch globs)."""
    return not patterns or any(fnmatch.fnmatchcase(name, p) or fnmatch.fnmatchcase(stage, p)
                               for p in patterns)


def _results_cases(vm: dict, rm: dict, where) -> dict[str, dict]:
    """The results' cases by name, each one and each output field known to the vectors."""
    known = {c["name"]: c for c in vm["cases"]}
    got = {}
    for c in rm["cases"]:
        if c["name"] not in known:
            raise OracleError(f"{where}: case {c['name']!r} is not in the vectors (results of "
                              f"another suite version, or a misspelt name)")
        extra = sorted(set(c["outputs"]) - set(known[c["name"]]["outputs"]))
        if extra:
            raise OracleError(f"{where}: case {c['name']!r}: {extra[0]!r} is not one of its "
                              f"outputs ({', '.join(known[c['name']]['outputs'])})")
        got[c["name"]] = c
    return got


def _result_field(results_dir, ref: dict, want: np.ndarray, tol: dict, what: str, name: str):
    """The comparison of one result file with its vector; the data is read only when its
    header's shape matches (so a huge declared array is never loaded)."""
    path = files.inside(results_dir, ref["file"], what)
    h = files.npy_header(path, what)
    for key, have in (("dtype", h.dtype.name), ("shape", list(h.shape))):
        if key in ref and ref[key] != have:
            raise OracleError(f"{path}: {key} {have} differs from the results manifest's "
                              f"{ref[key]} ({what})")
    if "sha256" in ref and files.sha256(path) != ref["sha256"]:
        raise OracleError(f"{path}: sha256 differs from the results manifest ({what})")
    if h.shape != want.shape:
        return _failed(name, tol, f"shape {list(h.shape)}, want {list(want.shape)}")
    return compare_field(name, files.npy_data(h), want, tol)


def check(vectors_dir, results_dir, patterns: list[str] | None = None) -> list[CaseResult]:
    """Every selected vector case against the results (OracleError on a bad file)."""
    vm = suite.read_manifest(vectors_dir, "vectors")
    rm = suite.read_manifest(results_dir, "results")
    got_cases = _results_cases(vm, rm, files.inside(results_dir, suite.MANIFEST, "manifest"))
    out = []
    for entry in vm["cases"]:
        if not selected(entry["name"], entry["stage"], patterns):
            continue
        case = suite.load_case(vectors_dir, entry)
        if case.name not in got_cases:
            out.append(CaseResult(case.name, "MISSING", []))
            continue
        refs = got_cases[case.name]["outputs"]
        fields = []
        for f, want in case.outputs.items():
            tol = case.tolerances[f]
            if f in refs:
                fields.append(_result_field(results_dir, refs[f], want, tol,
                                            f"{case.name} output {f}", f))
            elif f not in case.optional:
                fields.append(_failed(f, tol, "missing from the results"))
        out.append(CaseResult(case.name, "PASS" if all(f.ok for f in fields) else "FAIL",
                              fields))
    if not out:
        raise OracleError(f"no case of {vectors_dir} matches --select {','.join(patterns)}")
    return out


def table(results: list[CaseResult]) -> str:
    """The report: one row per case (its worst field), then a line per failing field."""
    width = max(len(r.name) for r in results)
    lines = [f"{'case':<{width}}  {'status':<7}  {'field':<14}  {'max abs':>9}  {'max rel':>9}  "
             f"tolerance"]
    for r in results:
        w = r.worst
        if w is None:
            lines.append(f"{r.name:<{width}}  {r.status:<7}  {'-':<14}  {'-':>9}  {'-':>9}  -")
            continue
        rel = "-" if w.max_rel is None else f"{w.max_rel:.2e}"
        lines.append(f"{r.name:<{width}}  {r.status:<7}  {w.field:<14}  {w.max_abs:>9.2e}  "
                     f"{rel:>9}  {_tol_text(w.tolerance)}")
        lines += [f"{'':<{width}}    {f.field}: {f.note}" for f in r.fields if not f.ok]
    n_pass = sum(r.status == "PASS" for r in results)
    lines.append(f"{n_pass}/{len(results)} cases pass")
    return "\n".join(lines)
