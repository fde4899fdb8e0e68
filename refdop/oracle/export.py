"""`oracle export` and `oracle run`: build the cases, compute refdop's outputs, write them.

`export` builds every case's inputs from one seed, then computes the outputs from
those inputs alone (the same `solve` that `run` applies to a stored suite), so a
vector never depends on anything the files do not hold. Inputs are drawn only with
Generator.random, .integers, .standard_normal (and .normal, .choice, .permutation, which
are exact arithmetic on those bit streams) and built with exact operations (+ - * /,
sqrt, powers of two, roundings) or drawn by Pillow from integer coordinates: no libm
or BLAS call makes an input, so inputs are the same bits on every machine with the same
library versions. The one exception is fetch's pose table (`valid`, a bool input of the
fetch steps and of search.fetch_terminal): trigonometry and LAPACK, thresholded far from
its edges (tests pin it).
"""

from __future__ import annotations

import pathlib
import platform
import subprocess
from importlib import metadata

import numpy as np

import refdop
from refdop.oracle import (
    cases_nn,
    cases_search,
    cases_search_build,
    cases_select,
    cases_sim,
    files,
    suite,
)
from refdop.oracle.check import selected
from refdop.oracle.schema import MAX_SEED
from refdop.oracle.suite import Case, OracleError

#: kind -> compute(inputs, params) -> outputs; every kind refdop can solve
KINDS = {**cases_sim.KINDS, **cases_nn.KINDS, **cases_select.KINDS, **cases_search.KINDS}
#: the stages in the order they run in DOP, each with the module that builds it (each
#: builder draws from its own child of the seed, so adding a case to one changes no other)
BUILDERS = (("sim", cases_sim.build), ("nn", cases_nn.build),
            ("eq2/eq3", cases_select.build), ("search", cases_search_build.build))


def check_seed(seed, what: str = "seed") -> int:
    """seed, checked: an integer in [0, 2**63 - 1] (OracleError otherwise)."""
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or not \
            0 <= seed <= MAX_SEED:
        raise OracleError(f"{what} must be an integer in [0, 2**63 - 1], got {seed!r}")
    return int(seed)


def build_cases(seed: int = 0) -> list[Case]:
    """Every case, inputs only; each builder draws from its own child of `seed`."""
    children = np.random.SeedSequence(check_seed(seed)).spawn(len(BUILDERS))
    cases = []
    for (_, build), child in zip(BUILDERS, children, strict=True):
        cases += build(np.random.default_rng(child))
    names = [c.name for c in cases]
    if len(set(names)) != len(names):
        dup = sorted({n for n in names if names.count(n) > 1})
        raise AssertionError(f"duplicate case names: {dup}")
    return cases


def solve(case: Case) -> dict[str, np.ndarray]:
    """refdop's outputs for a case, computed from its inputs and params."""
    if case.kind not in KINDS:
        raise OracleError(f"case {case.name}: unknown kind {case.kind!r}; this refdop knows "
                          f"{', '.join(sorted(KINDS))}")
    return {k: np.asarray(v) for k, v in KINDS[case.kind](case.inputs, case.params).items()}


def _git(root: pathlib.Path, *args: str) -> str | None:
    """git's output (lines kept as they are: porcelain status starts with a space)."""
    try:
        out = subprocess.run(["git", *args], cwd=root, capture_output=True, text=True,
                             timeout=10, check=True)
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.rstrip("\n")


def provenance(out_dir, code_root=None) -> dict:
    """Where a suite comes from, at export time (not compared): the git commit of the code
    and whether its tracked files differ from that commit (`git_dirty`, with the changed
    `dirty_paths`), the directory being written excluded; None for both when the code is
    not a git checkout of its own (an installed package). And the library versions."""
    root = pathlib.Path(code_root or pathlib.Path(refdop.__file__).resolve().parents[1])
    top = _git(root, "rev-parse", "--show-toplevel")
    commit = dirty = paths = None
    if top is not None and pathlib.Path(top).resolve() == root.resolve():
        commit = _git(root, "rev-parse", "HEAD")
        spec = ["--", "."]
        out = pathlib.Path(out_dir).resolve()
        if out == root.resolve() or root.resolve() in out.parents:
            spec.append(f":(exclude){out.relative_to(root.resolve()).as_posix()}")
        status = _git(root, "status", "--porcelain", "--untracked-files=no", *spec)
        if status is not None:
            paths = sorted(line[3:] for line in status.splitlines() if line.strip())
            dirty = bool(paths)
    versions = {}
    for dist in ("numpy", "numba", "pillow", "pymunk"):
        try:
            versions[dist] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            versions[dist] = None
    return {"git_commit": commit, "git_dirty": dirty, "dirty_paths": paths,
            "python": platform.python_version(), "versions": versions}


def export(root, seed: int = 0) -> list[Case]:
    """Write the whole suite to `root` (module docstring); returns the cases."""
    seed = check_seed(seed)
    files.check_target(root, suite.MANIFEST, "vectors")  # before the work, not after
    cases = build_cases(seed)
    for c in cases:
        c.outputs = solve(c)
    command = "python -m refdop.oracle export DIR" + (f" --seed {seed}" if seed else "")
    meta = {"refdop_version": refdop.__version__, "command": command,
            "config": {"seed": seed, "stages": sorted({c.stage for c in cases})}}
    suite.write_vectors(root, cases, meta, provenance(root))
    return cases


def run(vectors_dir, out_dir, patterns: list[str] | None = None) -> int:
    """refdop as an implementation under test: solve every selected case, write results."""
    m = suite.read_manifest(vectors_dir, "vectors")
    files.check_target(out_dir, suite.MANIFEST, "results")
    outputs = {}
    for entry in m["cases"]:
        if selected(entry["name"], entry["stage"], patterns):
            outputs[entry["name"]] = solve(suite.load_case(vectors_dir, entry))
    if not outputs:
        raise OracleError(f"no case of {vectors_dir} matches --select {','.join(patterns)}")
    suite.write_results(out_dir, outputs, f"refdop {refdop.__version__}")
    return len(outputs)
