"""The client's files: the grid's manifest, results.jsonl, checkpoints, the two logs.

Only the client writes here, through refdop.storage: the directory, its lock, its
temporary files and the manifest's frame (refdop.storage.outdir.OutDir), the lines
(refdop.storage.results); the checkpoints and their digests through
refdop.experiment.checkpoints. A finished unit is saved as: its checkpoint first
(written to a temporary name and renamed, with its digest), then its lines, each
appended and fsync'd, one after the other. A run is done when every iteration is in
results.jsonl and, for an algorithm that checkpoints, its checkpoint verifies and
carries the run's identity, so a sweep killed at any point resumes by re-running exactly
the runs that are not done. A re-run's lines that were already stored are checked
against them by digest and not written again: no run is ever duplicated.

manifest.json, written before anything else:

    format          "refdop-reproduce"
    format_version  1
    version         refdop.__version__ (a string)
    tasks           {task: the task's sweep identity: task, config, sim, version
                     (refdop.storage.schema.sweep_identity), the key its task}
    digest          sha256 of format, version and tasks (refdop.storage.outdir.digest_of)

A later sweep may add tasks, algorithms and seeds, but a task whose config or
simulator differs, or another refdop version, is refused with one line.

units.jsonl, one line per finished unit: task (a task), algo (a name), seed (in
[0, 2**63)), seconds (a number >= 0), cpu_seconds (a number >= 0 or null), worker (a
string). invocations.jsonl, one line per invocation: seconds (>= 0), ran, resumed,
failed (integers >= 0), executor (a string), machine (an object), hosts (a list of
strings), finished (a string). Both are read back (the report's times) with the schema
of results.jsonl's reader: a torn last line is cut, any other bad line is one error.
"""

from __future__ import annotations

import functools
import json
import math
import os

from refdop import __version__
from refdop.errors import RefdopError
from refdop.experiment import checkpoints
from refdop.experiment.unit import Unit
from refdop.reproduce.grid import Grid
from refdop.storage import jsonio, schema
from refdop.storage.files import append_bytes, read_bytes, truncate
from refdop.storage.outdir import OutDir, first_difference, identity
from refdop.storage.results import ResultsFile, Stored, parse_line

FORMAT = "refdop-reproduce"
FORMAT_VERSION = 1
DIGESTED = ("format", "version", "tasks")
LOG_BYTES = 2**28
UNIT_LOG = {"task": "task", "algo": "name", "seed": "seed", "seconds": "seconds",
            "cpu_seconds": "seconds or null", "worker": "text"}
INVOCATION_LOG = {"seconds": "seconds", "ran": "count", "resumed": "count",
                  "failed": "count", "executor": "text", "machine": "object",
                  "hosts": "texts", "finished": "text"}


@functools.lru_cache(maxsize=16)  # building a simulator (fetch's) takes a while
def task_sim(task: str, config_json: str):
    """The simulator of `task` built with the config (JSON), once per process."""
    from refdop import config as cfg
    from refdop.experiment.harness import make_sim

    return make_sim(task, cfg.from_dict(json.loads(config_json)))


def task_identity(task: str, config: dict) -> dict:
    """The task's identity: its full config, its simulator's options, the version.

    A constructor argument that shares its name with a method (nav's `reward`, kept as
    `reward_mode`) would enter the options as the method's repr, which differs from
    process to process; the config already holds what decides it, so it is left out."""
    sim = task_sim(task, json.dumps(config, sort_keys=True))
    ident = identity(task, config, sim)
    ident["sim"] = {k: v for k, v in ident["sim"].items()
                    if not callable(getattr(sim, k, None))}
    return ident


def grid_identity(grid: Grid) -> dict[str, dict]:
    return {t: task_identity(t, grid.configs[t]) for t in grid.tasks}


def _check_manifest(m: dict, path: str) -> None:
    schema.text(m["version"], path, "version")
    tasks = schema.obj(m["tasks"], path, "tasks")
    for t, ident in tasks.items():
        schema.choice(t, path, "tasks (a key)", schema.TASKS)
        schema.sweep_identity(ident, path, f"tasks.{t}")
        if ident["task"] != t:
            raise schema.bad(path, f"tasks.{t}.task", repr(t), ident["task"])


def _check_log(entry, where: str, fields: dict) -> None:
    if not isinstance(entry, dict):
        raise RefdopError(f"{where}: a log line must be a JSON object")
    for k, kind in fields.items():
        v = schema.need(entry, k, where)
        if kind == "task":
            schema.choice(v, where, k, schema.TASKS)
        elif kind == "name":
            schema.text(v, where, k, schema.NAME, "an algorithm name")
        elif kind == "seed":
            schema.integer(v, where, k)
        elif kind == "count":
            schema.integer(v, where, k, 0, 10**12)
        elif kind.startswith("seconds"):
            if v is not None or kind == "seconds":
                schema.number(v, where, k, 0.0)
        elif kind == "object":
            schema.obj(v, where, k)
            schema.plain(v, where, k)
        elif kind == "texts":
            if not isinstance(v, list):
                raise schema.bad(where, k, "a list of strings", v)
            for n, x in enumerate(v):
                schema.text(x, where, f"{k}[{n}]")
        else:
            schema.text(v, where, k)
    schema.only(entry, fields, where, "the log line")


class Store:
    """The output directory of one reproduction (see the module docstring)."""

    def __init__(self, out: str):
        self.out = out
        self.dir = OutDir(out)
        self.results = ResultsFile(self.dir.file("results.jsonl"))
        self.checkpoints = self.dir.file("checkpoints")
        self.figures = self.dir.file("figures")

    def prepare(self) -> None:
        self.dir.make("checkpoints", "figures")

    def lock(self):
        return self.dir.lock()

    def check_files(self, units: list[Unit]) -> None:
        """Refuse, before any work, a link or a non-file where a file will be written."""
        names = ["manifest.json", "results.jsonl", "units.jsonl", "invocations.jsonl"]
        for u in units:
            ck = os.path.relpath(self.checkpoint_path(u), self.out)
            names += [ck, ck + ".sha256"]
        self.dir.check_files(names)

    def clean_temps(self) -> list[str]:
        return self.dir.clean_temps("checkpoints", "figures")

    # --- identity -------------------------------------------------------------------------
    def read_manifest(self) -> dict | None:
        return self.dir.read_manifest(FORMAT, FORMAT_VERSION, DIGESTED, _check_manifest)

    def claim(self, grid: Grid) -> None:
        """Write the manifest first, or check that it is this grid's; one line if not."""
        ident = grid_identity(grid)
        m = self.read_manifest()
        where = f"--out {self.out!r}"
        if m is None:
            if os.path.lexists(self.results.path) and os.path.getsize(self.results.path):
                raise RefdopError(f"{where} holds a results.jsonl but no manifest.json: not a "
                                  "reproduction's; choose another --out")
            tasks = ident
        else:
            if m["version"] != __version__:
                raise RefdopError(f"{where} was written by refdop {m['version'][:60]}, "
                                  f"this is {__version__}; choose another --out")
            for t in grid.tasks:
                if t in m["tasks"] and m["tasks"][t] != ident[t]:
                    raise RefdopError(f"{where} holds another {t} grid "
                                      f"({_difference(m['tasks'][t], ident[t])}); "
                                      "choose another --out")
            tasks = {**m["tasks"], **ident}
            if tasks == m["tasks"]:
                return
        self.dir.write_manifest({"format": FORMAT, "version": __version__, "tasks": tasks},
                                FORMAT, FORMAT_VERSION, DIGESTED)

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

    def checkpoint_problem(self, unit: Unit) -> str | None:
        """What is wrong with a unit's checkpoint (refdop.experiment.checkpoints), or None."""
        ident = checkpoints.run_identity(unit.task, unit.algo, unit.seed, unit.config)
        return checkpoints.problem(self.checkpoint_path(unit), ident)

    def finished(self, unit: Unit, rows: dict, checkpoints: bool) -> bool:
        """All iterations stored and, when the algorithm has one, a sound checkpoint."""
        if set(rows) != set(range(1, unit.iterations + 1)):
            return False
        return not checkpoints or self.checkpoint_problem(unit) is None

    def save(self, result, rows: dict) -> int:
        """Save a finished unit (checkpoint, then lines); returns the lines appended, and
        adds them to `rows` (the unit's stored lines, which its new lines must match)."""
        unit = result.unit
        records = result.records or tuple(_record(line, unit) for line in result.lines)
        if [r.iteration for r in records] != list(range(1, unit.iterations + 1)):
            raise RefdopError(f"{unit}: its worker returned iterations "
                              f"{[r.iteration for r in records]}, expected 1..{unit.iterations}")
        for r in records:
            old = rows.get(r.iteration)
            if old is not None and old.digest != r.digest:
                raise RefdopError(f"{self.results.path}: {unit} iteration {r.iteration} "
                                  "differs from the stored line (was the code or an installed "
                                  "package changed?); choose another --out")
        if result.checkpoint is not None:
            checkpoints.save(self.checkpoint_path(unit), result.checkpoint)
        new = [r for r in records if r.iteration not in rows]
        for r in new:
            self.results.append(r.text)
            rows[r.iteration] = Stored(0, r.digest, r.metrics, r.seconds)
        return len(new)

    # --- the logs: invocations.jsonl and units.jsonl -------------------------------------
    def _log(self, name: str, entry: dict) -> None:
        append_bytes(self.dir.file(name), (jsonio.dumps(entry) + "\n").encode("utf-8"))

    def _read_log(self, name: str, fields: dict) -> list[dict]:
        path = self.dir.file(name)
        data = read_bytes(path, LOG_BYTES, "log")
        if not data:
            return []
        lines = jsonio.decode(data, path).split("\n")
        tail = lines.pop()
        if tail.strip():
            try:
                jsonio.loads(tail, f"{path}:{len(lines) + 1}")
            except jsonio.NotJSON:  # an entry torn by a kill: it is only a log
                truncate(path, len(data) - len(tail.encode("utf-8")))
            else:
                lines.append(tail)
                append_bytes(path, b"\n", "repair")
        out = []
        for n, line in enumerate(lines, 1):
            if line.strip():
                where = f"{path}:{n}"
                try:
                    entry = jsonio.loads(line, where)
                    _check_log(entry, where, fields)
                except RefdopError as e:
                    raise RefdopError(f"{e} (it is a log of times only: delete the line or "
                                      "the file and run the same command)") from None
                out.append(entry)
        return out

    def check_logs(self) -> None:
        """Read both logs now, so that a bad one is refused before any work."""
        self.invocations()
        self.unit_times()

    def log_invocation(self, entry: dict) -> None:
        """What this invocation did (wall time, runs, executor), in invocations.jsonl."""
        self._log("invocations.jsonl", entry)

    def invocations(self) -> list[dict]:
        return self._read_log("invocations.jsonl", INVOCATION_LOG)

    def log_unit(self, result) -> None:
        """A finished unit's wall and CPU time and worker, in units.jsonl."""
        u = result.unit
        cpu = result.cpu_seconds
        self._log("units.jsonl", dict(task=u.task, algo=u.algo, seed=u.seed,
                                      seconds=round(max(result.seconds, 0.0), 3),
                                      cpu_seconds=round(cpu, 3) if math.isfinite(cpu) else None,
                                      worker=str(result.worker)))

    def unit_times(self) -> dict[tuple[str, str, int], dict]:
        """The latest units.jsonl entry of each (task, algo, seed); a CPU time that was
        not measured (null) reads as NaN."""
        return {(e["task"], e["algo"], e["seed"]): {
            **e, "cpu_seconds": math.nan if e["cpu_seconds"] is None else e["cpu_seconds"]}
            for e in self._read_log("units.jsonl", UNIT_LOG)}


def _record(line: str, unit: Unit):
    """A line returned without its Record (built by hand): parsed and checked once."""
    from refdop.storage.results import Record

    r = parse_line(line, f"{unit} (returned by its worker)")
    return Record(r["task"], r["algo"], r["seed"], r["iteration"], line, r["digest"],
                  r["metrics"], float(r["timing"]["total"]))


def _difference(stored: dict, current: dict) -> str:
    """The first differing key of two task identities, one level down into config/sim."""
    for part in ("config", "sim"):
        if isinstance(stored.get(part), dict) and isinstance(current.get(part), dict):
            diff = first_difference(stored[part], current[part])
            if diff:
                return f"{part} {diff}"
    return first_difference(stored, current) or "identity differs"
