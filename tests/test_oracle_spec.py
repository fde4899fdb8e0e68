"""The specification (docs/oracle.md, docs/spec/) against the code and the vectors: what it
writes out (nav's disc bitmaps, the conventions table, the torch adapter) is what refdop
does, and every kind of case has its section."""

from __future__ import annotations

import json
import pathlib
import re

import numpy as np
import pytest
from oracle_mutants import MUTANTS

import sims
from refdop.oracle import suite
from refdop.oracle.check import check

ROOT = pathlib.Path(__file__).resolve().parents[1]
DOC = (ROOT / "docs" / "oracle.md").read_text()
SPEC = ROOT / "docs" / "spec"
VECTORS = ROOT / "tests" / "oracle"


def _blocks(text: str) -> list[str]:
    return re.findall(r"```[a-z]*\n(.*?)```", text, flags=re.S)


def test_nav_discs_in_the_spec_are_what_refdop_draws():
    discs = {}
    for b in _blocks((SPEC / "nav.md").read_text()):
        rows = b.split()
        if rows and all(set(r) <= {".", "#"} and len(r) == len(rows) for r in rows):
            discs[len(rows)] = np.array([[ch == "#" for ch in r] for r in rows])
    assert sorted(discs) == [4, 8]
    for c, disc in discs.items():
        sim = sims.make("nav", obs_size=4 * c)
        state = np.array([0, 5, 10, 15, 12, 3])  # robot j on square 5 j, targets elsewhere
        img = sim.observe_u8(state)
        for j, q in enumerate(state[:3]):
            r, col = divmod(int(q), 4)
            block = img[:, r * c:(r + 1) * c, col * c:(col + 1) * c]
            assert np.array_equal(block[j] == 255, disc), (c, j)
            assert not block[[k for k in range(3) if k != j]].any()


def _table_rows(text: str, header: str) -> list[list[str]]:
    part = text[text.index(header):]
    rows = []
    for line in part.splitlines()[1:]:
        if line.startswith("|") and not line.startswith(("| rule", "|---")):
            rows.append([cell.strip().strip("`") for cell in line.strip("|").split("|")])
        elif rows and not line.startswith("|"):
            break
    return rows


def test_the_conventions_table_lists_every_mutant_and_its_case():
    rows = _table_rows(DOC, "## Conventions, and the planted bugs")
    table = {mutant: case for _, case, mutant in rows}
    assert table == {name: case for name, (_, _, case) in MUTANTS.items()}
    names = {c["name"] for c in json.loads((VECTORS / suite.MANIFEST).read_text())["cases"]}
    assert set(table.values()) <= names


def test_every_kind_has_its_specification():
    spec = "\n".join(p.read_text() for p in SPEC.glob("*.md"))
    kinds = {c["kind"] for c in json.loads((VECTORS / suite.MANIFEST).read_text())["cases"]}
    missing = [k for k in sorted(kinds) if f"`{k}`" not in spec]
    assert not missing


@pytest.mark.benchmark
def test_the_torch_adapter_in_the_doc_passes_the_network_cases(tmp_path):
    torch = pytest.importorskip("torch")
    code = next(b for b in _blocks(DOC) if b.startswith("# oracle-adapter: torch"))
    ns: dict = {}
    exec(compile(code, "docs/oracle.md[torch]", "exec"), ns)
    torch.set_num_threads(1)
    m = json.loads((VECTORS / suite.MANIFEST).read_text())
    outputs = {}
    for entry in m["cases"]:
        if entry["stage"] == "nn":
            case = suite.load_case(VECTORS, entry)
            outputs[entry["name"]] = ns["solve_nn"](entry["kind"], case.inputs, entry["params"])
    suite.write_results(tmp_path / "r", outputs, "docs/oracle.md torch adapter")
    results = check(VECTORS, tmp_path / "r", ["nn"])
    assert len(results) >= 9 and all(r.status == "PASS" for r in results), [
        (r.name, r.worst.field, r.worst.note) for r in results if r.status != "PASS"]


def test_the_io_loop_in_the_doc_writes_results_that_pass(tmp_path):
    """docs/oracle.md's I/O loop with the example adapter's solvers (a 0-d loss included)."""
    from oracle_mutants import load
    code = next(b for b in _blocks(DOC) if b.startswith("# oracle-adapter: io"))
    ns: dict = {}
    exec(compile(code, "docs/oracle.md[io]", "exec"), ns)
    solvers = load().SOLVERS
    kinds = ("eq2", "eq3", "td_targets", "qnet_grads")
    ns["run"](str(VECTORS), str(tmp_path / "r"),
              lambda kind, p, x: solvers[kind](x, p) if kind in kinds else None)
    results = check(VECTORS, tmp_path / "r", ["eq2", "eq3", "td", "nn.grads.*"])
    assert len(results) >= 20 and all(r.status == "PASS" for r in results), [
        (r.name, r.status) for r in results if r.status != "PASS"]


def test_the_sizes_in_the_doc_are_the_committed_suites():
    """docs/oracle.md's "100 cases, 1,653 files, 4.3 MB, of which the 31 search cases ..."."""
    prov = json.loads((VECTORS / suite.PROVENANCE).read_text())["suite"]
    n = len(json.loads((VECTORS / suite.MANIFEST).read_text())["cases"])
    search = list(VECTORS.glob("search.*/*/*.npy"))
    want = (f"{n} cases, {prov['files']:,} files, {prov['bytes'] / 1e6:.1f} MB, of which the "
            f"{len(list(VECTORS.glob('search.*')))} search cases are {len(search):,} files "
            f"and {sum(p.stat().st_size for p in search) / 1e6:.1f} MB")
    assert want in " ".join(DOC.split()), want
