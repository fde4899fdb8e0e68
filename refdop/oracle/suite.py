"""The oracle's files: a JSON manifest and one .npy per array (docs/oracle.md, "Files").

    DIR/manifest.json                 schema, versions, the command, the config, the digest,
                                      the cases
    DIR/provenance.json               the git commit, library versions, sizes (not compared)
    DIR/<case>/inputs/<field>.npy     what an implementation is given
    DIR/<case>/outputs/<field>.npy    what it must compute

A results directory (another implementation's outputs) has the same layout with
`"kind": "results"`, an `implementation`, no inputs and no tolerances. Everything in a
vectors manifest is a function of the cases alone (no time stamps, no absolute paths),
so two exports on one machine give byte-identical files, except provenance.json.
The manifest's `digest` (sha256 of its canonical JSON without the digest) covers the
tolerances, docs and file hashes: a hand-edited golden is refused.
"""

from __future__ import annotations

import hashlib
import json
import pathlib
from collections import Counter
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from refdop.oracle import files, schema
from refdop.oracle.files import OracleError
from refdop.oracle.schema import SCHEMA, SCHEMA_VERSION

MANIFEST = "manifest.json"
PROVENANCE = "provenance.json"
__all__ = ["SCHEMA", "SCHEMA_VERSION", "MANIFEST", "PROVENANCE", "OracleError", "Case",
           "exact", "close", "write_vectors", "write_results", "read_manifest", "load_array",
           "load_case", "digest"]


def exact() -> dict:
    """Tolerance of an exact quantity: every element equal (ints, bools, masks, counts)."""
    return {"kind": "exact"}


def close(atol: float, rtol: float) -> dict:
    """Tolerance of a float quantity: |got - want| <= atol + rtol |want| per element."""
    return {"kind": "close", "atol": float(atol), "rtol": float(rtol)}


@dataclass
class Case:
    """One conformance vector: inputs -> outputs of one `kind` of computation.

    name is "<stage>.<...>"; params are JSON scalars; tolerances map every output
    field to `exact()` or `close(...)`; fields in `optional` may be left out of a
    results directory (intermediate values that help to find where an error starts);
    fields in `platform` are those whose refdop value passes through BLAS or libm
    (exp, log, pow, trigonometry), so that their last bits may differ between machines
    (manifest `"bitwise": false`); every other output is the same bits everywhere.
    """

    name: str
    kind: str
    doc: str
    params: dict[str, Any]
    inputs: dict[str, np.ndarray]
    outputs: dict[str, np.ndarray] = field(default_factory=dict)
    tolerances: dict[str, dict] = field(default_factory=dict)
    optional: tuple[str, ...] = ()
    platform: tuple[str, ...] = ()

    @property
    def stage(self) -> str:
        return self.name.split(".")[0]

    @property
    def precision(self) -> str:
        """The float precision an implementation must compute in: float32 for the float32
        networks, float64 for everything else."""
        return "float32" if self.params.get("dtype") == "float32" else "float64"


def digest(manifest: dict) -> str:
    """sha256 of the manifest's canonical JSON (sorted keys, no spaces) without `digest`."""
    body = {k: v for k, v in manifest.items() if k != "digest"}
    text = json.dumps(body, sort_keys=True, separators=(",", ":"), allow_nan=False)
    return hashlib.sha256(text.encode()).hexdigest()


def _old_files(root: pathlib.Path) -> tuple[str, ...]:
    """The files the manifest already in `root` names (to remove those not rewritten)."""
    try:
        m = files.read_json(root / MANIFEST, "manifest")
        return tuple(ref["file"] for c in m["cases"] for part in ("inputs", "outputs")
                     for ref in c.get(part, {}).values())
    except (OracleError, KeyError, TypeError, AttributeError):
        return ()


def write_vectors(root, cases: list[Case], meta: dict, provenance: dict) -> dict:
    """Write a vectors directory (manifest.json, provenance.json, every array) whole or not
    at all; returns the manifest."""
    for c in cases:
        if set(c.tolerances) != set(c.outputs) or not set(c.platform) <= set(c.outputs):
            raise OracleError(f"case {c.name}: tolerances {sorted(c.tolerances)} and platform "
                              f"{sorted(c.platform)} do not match outputs {sorted(c.outputs)}")
    with files.Staged(root, MANIFEST, "vectors") as out:
        return _write_vectors(out, cases, meta, provenance)


def _write_vectors(out: files.Staged, cases: list[Case], meta: dict, provenance: dict) -> dict:
    stale, entries, nbytes = _old_files(out.root), [], 0
    for c in cases:
        entry = {"name": c.name, "stage": c.stage, "kind": c.kind, "doc": c.doc,
                 "precision": c.precision, "params": c.params, "inputs": {}, "outputs": {}}
        for part, arrays in (("inputs", c.inputs), ("outputs", c.outputs)):
            for f, a in arrays.items():
                rel = f"{c.name}/{part}/{f}.npy"
                entry[part][f] = {"file": rel, **out.save_npy(rel, a)}
                nbytes += (out.stage / rel).stat().st_size
                if part == "outputs":
                    entry[part][f].update(tolerance=c.tolerances[f], required=f not in c.optional,
                                          bitwise=f not in c.platform)
        entries.append(entry)
    m = {"schema": SCHEMA, "schema_version": SCHEMA_VERSION, "kind": "vectors", **meta,
         "cases": entries}
    m = {**{k: v for k, v in m.items() if k != "cases"}, "digest": digest(m), "cases": entries}
    text = files.dumps(m)
    out.write_text(MANIFEST, text)
    n_files = len(out.files)
    provenance = {**provenance, "suite": {"files": n_files,
                                          "bytes": nbytes + len(text.encode())}}
    out.write_text(PROVENANCE, files.dumps(provenance))
    out.commit(stale)
    return m


def write_results(root, outputs: dict[str, dict[str, np.ndarray]], implementation: str) -> None:
    """Write a results directory, {case name: {field: array}} in the vectors' layout."""
    with files.Staged(root, MANIFEST, "results") as out:
        stale, entries = _old_files(out.root), []
        for name, fields in outputs.items():
            refs = {f: {"file": f"{name}/outputs/{f}.npy"} for f in fields}
            for f, a in fields.items():
                refs[f].update(out.save_npy(refs[f]["file"], np.asarray(a)))
            entries.append({"name": name, "outputs": refs})
        out.write_text(MANIFEST, files.dumps({
            "schema": SCHEMA, "schema_version": SCHEMA_VERSION, "kind": "results",
            "implementation": implementation, "cases": entries}))
        out.commit(stale)


#: (kind, sha256 of a manifest's bytes) of the manifests read_manifest accepted: a check
#: reads one suite's manifest once per command, and a checker that runs many commands
#: in one process (tests, CI scripts) validates its thousands of entries once
_ACCEPTED: set[tuple[str, str]] = set()


def read_manifest(root, kind: str) -> dict:
    """The manifest of `root`, checked: the JSON Schema (schema.py), `kind`, unique case
    names, stages, and for vectors the digest. OracleError (one line) otherwise."""
    path = files.inside(root, MANIFEST, "manifest")
    if not path.exists():
        raise OracleError(f"{path}: no such file (expected an oracle {kind} directory)")
    m, sha = files.read_json(path, "manifest", sha256=True)
    if (kind, sha) in _ACCEPTED:  # the same bytes, so the same verdict
        return m
    err = schema.validate(m, head_only=True)
    if not err and m["kind"] != kind:
        want = "an implementation's outputs" if kind == "results" else "a suite"
        err = f"kind must be {kind!r} ({want}), got {m['kind']!r}"
    if err or (err := schema.validate(m)):
        raise OracleError(f"{path}: {err}")
    counts = Counter(c["name"] for c in m["cases"])
    dup = sorted(n for n, k in counts.items() if k > 1)
    if dup:
        raise OracleError(f"{path}: case {dup[0]!r} appears more than once")
    if kind == "vectors":
        bad = [c["name"] for c in m["cases"] if c["stage"] != c["name"].split(".")[0]]
        if bad:
            raise OracleError(f"{path}: case {bad[0]!r}: stage differs from its name's first "
                              f"part")
        if m["digest"] != digest(m):
            raise OracleError(f"{path}: digest differs from the manifest's content: it was "
                              f"edited by hand (a tolerance, a doc or a hash changed); "
                              f"regenerate it with `oracle export`")
    _ACCEPTED.add((kind, sha))
    return m


def load_array(root, ref: dict, what: str, verify: bool = True) -> np.ndarray:
    """The array a vectors manifest entry points to, checked against its dtype, shape and
    (verify) sha256; OracleError when missing, unsafe, corrupt or unlike its entry."""
    path = files.inside(root, ref["file"], what)
    h = files.npy_header(path, what)
    if h.dtype.name != ref.get("dtype", h.dtype.name) or list(h.shape) != ref.get(
            "shape", list(h.shape)):
        raise OracleError(f"{path}: {h.dtype} {list(h.shape)} differs from the manifest's "
                          f"{ref.get('dtype')} {ref.get('shape')} ({what})")
    if verify and files.sha256(path) != ref["sha256"]:
        raise OracleError(f"{path}: sha256 differs from the manifest ({what}); the vector was "
                          f"edited by hand: regenerate it with `oracle export`")
    return files.npy_data(h)


def load_case(root, entry: dict) -> Case:
    """A vectors manifest entry (validated by read_manifest) with its arrays, as a Case."""
    name = entry["name"]
    inputs = {f: load_array(root, r, f"{name} input {f}") for f, r in entry["inputs"].items()}
    outs = {f: load_array(root, r, f"{name} output {f}") for f, r in entry["outputs"].items()}
    refs = entry["outputs"].items()
    return Case(name, entry["kind"], entry["doc"], entry["params"], inputs, outs,
                {f: r["tolerance"] for f, r in refs},
                tuple(f for f, r in refs if not r["required"]),
                tuple(f for f, r in refs if not r["bitwise"]))
