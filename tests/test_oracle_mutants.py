"""The checker against planted bugs: examples/oracle_adapter.py,
examples/oracle_adapter_search.py and the outside implementation examples/oracle_from_spec.py
pass, and each mutant (tests/oracle_mutants.py) fails on the case that names its bug."""

from __future__ import annotations

import json
import pathlib
import re

import pytest
from oracle_mutants import (
    ADAPTER,
    ADAPTERS,
    FROM_SPEC,
    FROM_SPEC_MODULES,
    MUTANTS,
    SEARCH_ADAPTER,
    load,
    mutant_source,
    source,
)

from refdop.oracle import __main__ as cli
from refdop.oracle.check import check

VECTORS = pathlib.Path(__file__).resolve().parent / "oracle"


def _results(name, tmp_path, capsys, select=None, adapter=None) -> pathlib.Path:
    mod = load(name, adapter)
    out = tmp_path / "results"
    assert mod.main([str(VECTORS), "--out", str(out), *(["--select", select] if select
                                                         else [])]) == 0
    capsys.readouterr()
    return out


@pytest.mark.parametrize("adapter", ADAPTERS + FROM_SPEC_MODULES, ids=lambda p: p.stem)
def test_the_adapters_are_independent_of_refdop(adapter):
    """No import of refdop or sims, at the top or inside a function."""
    imports = re.compile(r"^\s*(import|from)\s+(refdop|sims)\b", re.M)
    assert not imports.findall(source(adapter=adapter))


def _n_cases() -> int:
    return len(json.loads((VECTORS / "manifest.json").read_text())["cases"])


@pytest.mark.parametrize("adapter, at_least", [(ADAPTER, 55), (SEARCH_ADAPTER, 30),
                                               (FROM_SPEC, None)],
                         ids=lambda x: getattr(x, "stem", str(x)))
def test_the_original_adapters_pass_every_case_they_cover(tmp_path, capsys, adapter, at_least):
    """The outside implementation covers every case of the suite."""
    out = _results(None, tmp_path, capsys, adapter=adapter)
    results = check(VECTORS, out, load(adapter=adapter).CASES.split(","))
    assert len(results) >= (at_least or _n_cases()) and all(
        r.status == "PASS" for r in results), [(r.name, r.status) for r in results
                                               if r.status != "PASS"]


def test_every_mutant_has_its_own_case():
    cases = [case for _, _, case in MUTANTS.values()]
    assert len(MUTANTS) >= 60 and len(set(cases)) == len(cases)
    for name in MUTANTS:
        assert mutant_source(name) != source(name)


@pytest.mark.parametrize("name", sorted(MUTANTS))
def test_a_mutant_fails_and_the_check_names_its_case(name, tmp_path, capsys):
    case = MUTANTS[name][2]
    out = _results(name, tmp_path, capsys, select=case)
    rc = cli.main(["check", str(VECTORS), "--results", str(out), "--select", case])
    report = capsys.readouterr().out
    assert rc == 1
    failing = {ln.split()[0] for ln in report.splitlines() if " FAIL " in ln}
    assert failing == {case}, f"mutant {name} should fail {case}; failing: {sorted(failing)}"
