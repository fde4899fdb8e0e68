"""Shared pieces of the fault tests: finished sweeps made once per session, copied per test;
edits of results lines and manifests (with or without their digest recomputed); the
one-line assertion; the commands in a subprocess."""

from __future__ import annotations

import functools
import json
import os
import shutil
import subprocess
import sys
import tempfile

from refdop.storage.outdir import digest_of
from refdop.storage.results import line_digest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
#: a sweep of refdop.run: nav, DOP, 2 seeds, 2 iterations, tiny
RUN = ["nav", "--iterations", "2", "--seeds", "2", "--set", "T=2", "--set", "eval_episodes=2",
       "--set", "eval_horizon=5", "--set", "eval_descents=1", "--quiet"]
#: a reproduction: nav, DOP and vanilla-UCT, 1 seed, 1 iteration, tiny
REPRO = ["--tasks", "nav", "--algos", "dop", "vanilla-uct", "--seeds", "1", "--iterations", "1",
         "--set", "T=2", "--set", "eval_episodes=2", "--set", "eval_horizon=3",
         "--set", "eval_descents=1", "--quiet"]


def one_line(err: str, *needles: str) -> str:
    """stderr is one line (no traceback) holding every needle."""
    assert err.count("\n") == 1 and "Traceback" not in err, err
    for n in needles:
        assert n in err, err
    return err


def cli(module: str, *args, timeout: float = 300, env: dict | None = None):
    return subprocess.run([sys.executable, "-m", module, *args], capture_output=True,
                          text=True, timeout=timeout, cwd=ROOT, env=env)


@functools.cache
def finished_run(algo: str = "dop") -> str:
    """A finished refdop.run sweep (RUN), made once per session."""
    from refdop.run import main

    out = os.path.join(tempfile.mkdtemp(prefix="refdop-fault-"), "run")
    assert main([*RUN, "--algo", algo, "--out", out]) == 0
    return out


@functools.cache
def finished_repro() -> str:
    """A finished reproduction (REPRO), made once per session."""
    from refdop.reproduce.cli import main

    out = os.path.join(tempfile.mkdtemp(prefix="refdop-fault-"), "repro")
    assert main([*REPRO, "--workers", "1", "--out", out]) == 0
    return out


def copy(src: str, dst) -> str:
    shutil.copytree(src, dst, symlinks=True)
    return str(dst)


def rows(path) -> list[dict]:
    with open(path, encoding="utf-8") as fh:
        return [json.loads(ln) for ln in fh if ln.strip()]


def without_timing(path) -> list[dict]:
    return [{k: v for k, v in r.items() if k != "timing"} for r in rows(path)]


def by_key(path) -> dict:
    """The deterministic content of a results file by (task, algo, seed, iteration); fails
    on a duplicate."""
    out = {}
    for r in rows(path):
        key = (r["task"], r["algo"], r["seed"], r["iteration"])
        assert key not in out, f"duplicate line {key}"
        out[key] = {k: v for k, v in r.items() if k != "timing"}
    return out


def edit_line(path, lineno: int, edit, redigest: bool = False, text=None) -> None:
    """Apply `edit(row)` to line `lineno` of a results file; with `redigest`, recompute the
    line's digest as refdop would, so that only the schema can catch the edit. `text`,
    when given, makes the new line's text from the row (e.g. to write NaN)."""
    with open(path, encoding="utf-8") as fh:
        lines = fh.read().splitlines(keepends=True)
    row = json.loads(lines[lineno - 1])
    edit(row)
    if redigest:
        row["digest"] = line_digest(row)
    lines[lineno - 1] = (text(row) if text else json.dumps(row, sort_keys=True)) + "\n"
    with open(path, "w", encoding="utf-8") as fh:
        fh.write("".join(lines))


def edit_manifest(path, edit, digested=("task", "config", "sim", "version")) -> None:
    """Apply `edit(manifest)`, then recompute its digest over `digested`."""
    with open(path, encoding="utf-8") as fh:
        m = json.load(fh)
    edit(m)
    m["digest"] = digest_of({k: m[k] for k in digested})
    with open(path, "w", encoding="utf-8") as fh:
        json.dump(m, fh, sort_keys=True)


def nested(depth: int) -> str:
    return "[" * depth + "]" * depth


def descendants(pid: int) -> set[int]:
    """Every process below `pid` (Linux /proc)."""
    parent = {}
    for name in os.listdir("/proc"):
        if name.isdigit():
            try:
                with open(f"/proc/{name}/stat", encoding="ascii") as fh:
                    parent[int(name)] = int(fh.read().rsplit(")", 1)[1].split()[1])
            except (OSError, ValueError, IndexError):
                pass
    out, frontier = set(), {pid}
    while frontier:
        frontier = {p for p, pp in parent.items() if pp in frontier} - out
        out |= frontier
    return out


def alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat", encoding="ascii") as fh:
            return fh.read().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False
