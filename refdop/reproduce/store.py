"""The client's files: the grid's manifest, results.jsonl, checkpoints, the invocation log.

Only the client writes here. A finished unit is saved as: its checkpoint first
(written to a temporary name and renamed, with its digest), then its lines, each
appended and fsync'd, one after the other. A run is done when every iteration is in
results.jsonl and, for an algorithm that checkpoints, its checkpoint verifies, so a
sweep killed at any point resumes by re-running exactly the runs that are not done.
A re-run's lines that were already stored are checked against them by digest and
not written again: no run is ever duplicated.

manifest.json, written before anything else:

    format          "refdop-reproduce"
    format_version  1
    version         refdop.__version__
    tasks           {task: refdop.storage.outdir.identity(task, config, sim)}
    digest          sha256 of the three keys above (refdop.storage.outdir.digest_of)

A later sweep may add tasks, algorithms and seeds, but a task whose config or
simulator differs, or another refdop version, is refused with one line.
"""

from __future__ import annotations

import functools
import hashlib
import json
import os

from refdop import __version__
from refdop.errors import RefdopError
from refdop.reproduce.grid import Grid, Unit
from refdop.storage.outdir import (
    OutDir,
    digest_of,
    first_difference,
    identity,
    io_error,
    write_atomic,
)
from refdop.storage.results import ResultsFile, parse_line

FORMAT = "refdop-reproduce"
FORMAT_VERSION = 1
MANIFEST = "manifest.json"


def task_identity(task: str, config: dict) -> dict:
    """The task's identity: its full config, its simulator's options, the version.

    A constructor argument that shares its name with a method (nav's `reward`, kept as
    `reward_mode`) would enter the options as the method's repr, which differs from
    process to process; the config already holds what decides it, so it is left out."""
    return json.loads(_task_identity(task, json.dumps(config, sort_keys=True)))


@functools.lru_cache(maxsize=16)  # building a simulator (fetch's) takes a while
def _task_identity(task: str, config_json: str) -> str:
    from refdop import config as cfg
    from refdop.experiment.harness import make_sim

    config = json.loads(config_json)
    sim = make_sim(task, cfg.from_dict(config))
    ident = identity(task, config, sim)
    ident["sim"] = {k: v for k, v in ident["sim"].items()
                    if not callable(getattr(sim, k, None))}
    return json.dumps(ident, sort_keys=True)


def grid_identity(grid: Grid) -> dict[str, dict]:
    return {t: task_identity(t, grid.configs[t]) for t in grid.tasks}


class Store:
    """The output directory of one reproduction (see the module docstring)."""

    def __init__(self, out: str):
        self.out = out
        self.dir = OutDir(out)
        self.results = ResultsFile(os.path.join(out, "results.jsonl"))
        self.checkpoints = os.path.join(out, "checkpoints")
        self.figures = os.path.join(out, "figures")

    def prepare(self) -> None:
        for path in (self.out, self.checkpoints, self.figures):
            try:
                os.makedirs(path, exist_ok=True)
            except OSError as exc:
                raise io_error(path, exc, "create") from None

    def lock(self):
        return self.dir.lock()

    # --- identity -------------------------------------------------------------------------
    def read_manifest(self) -> dict | None:
        path = os.path.join(self.out, MANIFEST)
        if not os.path.lexists(path):
            return None
        try:
            with open(path, encoding="utf-8") as fh:
                m = json.load(fh)
        except (OSError, ValueError, UnicodeDecodeError) as exc:
            raise RefdopError(f"{path}: not a reproduction manifest ({type(exc).__name__}); "
                              "choose another --out") from None
        if not isinstance(m, dict) or m.get("format") != FORMAT \
                or m.get("format_version") != FORMAT_VERSION:
            raise RefdopError(f"{path}: not a {FORMAT} manifest (format version "
                              f"{FORMAT_VERSION}); choose another --out")
        body = {k: m.get(k) for k in ("format", "version", "tasks")}
        if m.get("digest") != digest_of(body):
            raise RefdopError(f"{path}: does not match its digest (edited or damaged); "
                              "restore it or choose another --out")
        return m

    def claim(self, grid: Grid) -> None:
        """Write the manifest first, or check that it is this grid's; one line if not."""
        ident = grid_identity(grid)
        m = self.read_manifest()
        where = f"--out {self.out!r}"
        if m is None:
            if os.path.exists(self.results.path) and os.path.getsize(self.results.path):
                raise RefdopError(f"{where} holds a results.jsonl but no {MANIFEST}: not a "
                                  "reproduction's; choose another --out")
            tasks = ident
        else:
            if m["version"] != __version__:
                raise RefdopError(f"{where} was written by refdop {m['version']}, this is "
                                  f"{__version__}; choose another --out")
            for t in grid.tasks:
                if t in m["tasks"] and m["tasks"][t] != ident[t]:
                    raise RefdopError(f"{where} holds another {t} grid "
                                      f"({_difference(m['tasks'][t], ident[t])}); "
                                      "choose another --out")
            tasks = {**m["tasks"], **ident}
            if tasks == m["tasks"]:
                return
        body = {"format": FORMAT, "version": __version__, "tasks": tasks}
        text = json.dumps({**body, "format_version": FORMAT_VERSION, "digest": digest_of(body)},
                          sort_keys=True, indent=1) + "\n"
        write_atomic(os.path.join(self.out, MANIFEST), text.encode("utf-8"))

    # --- runs -----------------------------------------------------------------------------
    def load(self) -> dict:
        """Stored lines by (task, algo, seed) and iteration (refdop.storage.results.ResultsFile)."""
        return self.results.load()

    @property
    def dropped(self) -> bool:
        """Whether load() cut a torn last line (a write that a kill interrupted)."""
        return bool(getattr(self.results, "dropped", False))

    def checkpoint_path(self, unit: Unit) -> str:
        return os.path.join(self.checkpoints, f"{unit.task}-{unit.algo}-seed{unit.seed}.npz")

    def finished(self, unit: Unit, rows: dict, checkpoints: bool) -> bool:
        """All iterations stored and, when the algorithm has one, a sound checkpoint."""
        if set(rows) != set(range(1, unit.iterations + 1)):
            return False
        if not checkpoints:
            return True
        from refdop.nn.checkpoint import verify_checkpoint

        return verify_checkpoint(self.checkpoint_path(unit)) is None

    def save(self, result, rows: dict) -> int:
        """Save a finished unit (checkpoint, then lines); returns the lines appended.
        `rows` are the unit's stored lines, which its new lines must match."""
        unit = result.unit
        parsed = [parse_line(line, f"{unit} (returned by its worker)") for line in result.lines]
        if [r["iteration"] for r in parsed] != list(range(1, unit.iterations + 1)):
            raise RefdopError(f"{unit}: its worker returned iterations "
                              f"{[r['iteration'] for r in parsed]}, expected 1..{unit.iterations}")
        for r in parsed:
            old = rows.get(r["iteration"])
            if old is not None and old.digest != r["digest"]:
                raise RefdopError(f"{self.results.path}: {unit} iteration {r['iteration']} "
                                  "differs from the stored line (was the code or an installed "
                                  "package changed?); choose another --out")
        if result.checkpoint is not None:
            from refdop.nn.checkpoint import record_digest

            path = self.checkpoint_path(unit)
            write_atomic(path, result.checkpoint)
            record_digest(path, hashlib.sha256(result.checkpoint).hexdigest())
        new = [(r, line) for r, line in zip(parsed, result.lines, strict=True)
               if r["iteration"] not in rows]
        for _, line in new:
            self.results.append(line)
        return len(new)

    # --- the logs: invocations.jsonl and units.jsonl -------------------------------------
    def _log(self, name: str, entry: dict) -> None:
        path = os.path.join(self.out, name)
        try:
            with open(path, "a", encoding="utf-8") as fh:
                fh.write(json.dumps(entry, sort_keys=True) + "\n")
        except OSError as exc:
            raise io_error(path, exc, "append to") from None

    def _read_log(self, name: str) -> list[dict]:
        path = os.path.join(self.out, name)
        if not os.path.exists(path):
            return []
        out = []
        with open(path, encoding="utf-8") as fh:
            for line in fh:
                try:
                    out.append(json.loads(line))
                except ValueError:
                    continue  # a torn last entry of a killed invocation: it is only a log
        return out

    def log_invocation(self, entry: dict) -> None:
        """What this invocation did (wall time, runs, executor), in invocations.jsonl."""
        self._log("invocations.jsonl", entry)

    def invocations(self) -> list[dict]:
        return self._read_log("invocations.jsonl")

    def log_unit(self, result) -> None:
        """A finished unit's wall and CPU time and worker, in units.jsonl."""
        u = result.unit
        self._log("units.jsonl", dict(task=u.task, algo=u.algo, seed=u.seed,
                                      seconds=round(result.seconds, 3),
                                      cpu_seconds=round(result.cpu_seconds, 3),
                                      worker=result.worker))

    def unit_times(self) -> dict[tuple[str, str, int], dict]:
        """The latest units.jsonl entry of each (task, algo, seed)."""
        return {(e["task"], e["algo"], e["seed"]): e for e in self._read_log("units.jsonl")
                if {"task", "algo", "seed"} <= set(e)}


def _difference(stored: dict, current: dict) -> str:
    """The first differing key of two task identities, one level down into config/sim."""
    for part in ("config", "sim"):
        if isinstance(stored.get(part), dict) and isinstance(current.get(part), dict):
            diff = first_difference(stored[part], current[part])
            if diff:
                return f"{part} {diff}"
    return first_difference(stored, current) or "identity differs"
