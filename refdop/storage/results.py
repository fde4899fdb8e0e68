"""results.jsonl: one JSON line per (task, algo, seed, iteration), appended and flushed.

Each line holds `task, algo, seed, iteration, metrics, timing, config, version, digest`.
`metrics` is deterministic (two runs with one seed and config write identical
metrics); wall times live in `timing` only, so comparing runs is a matter of
dropping one key. Lines are written with sorted keys.

`digest` is the sha256 of the line's deterministic content (every key but `timing`
and `digest`, as canonical JSON: refdop.storage.outdir.digest_of), so that a line edited
after it was written is caught on resume, naming file:line. Two runs with one seed
and config write the same digests.

Resuming: `ResultsFile.load()` reads what a previous invocation wrote. A run whose
iterations are all present is skipped; an unfinished run is re-run from its seed
(runs are deterministic), its stored iterations are checked against the new ones
(by digest) and kept, and only the missing ones are appended. Nothing written is lost.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from refdop import __version__
from refdop.errors import RefdopError
from refdop.storage.outdir import deferred_signals, digest_of, first_difference, io_error

REQUIRED = {"task": str, "algo": str, "seed": int, "iteration": int, "metrics": dict,
            "timing": dict, "config": dict, "version": str, "digest": str}
METRICS = ("reward", "success", "states_explored", "states_new", "dataset")
DIGESTED = ("task", "algo", "seed", "iteration", "metrics", "config", "version")


def line_digest(row: dict) -> str:
    """sha256 of the deterministic content of a results line (module docstring)."""
    return digest_of({k: row[k] for k in DIGESTED})


def record_line(task: str, algo: str, seed: int, iteration: int, metrics: dict,
                timing: dict, config: dict) -> str:
    """The JSON text of one results line (no newline), with its digest."""
    row = json.loads(json.dumps(dict(task=task, algo=algo, seed=seed, iteration=iteration,
                                     metrics=metrics, timing=timing, config=config,
                                     version=__version__), allow_nan=False))
    row["digest"] = line_digest(row)
    return json.dumps(row, sort_keys=True, allow_nan=False)


def parse_line(text: str, where: str, iterations: int | None = None) -> dict[str, Any]:
    """Parse and check one results line; `where` is 'path:line' for the error message.

    The checks, in order: JSON object, keys and types, iteration in [1, iterations],
    the metrics, the refdop version, and last the digest.
    """
    try:
        row = json.loads(text)
    except json.JSONDecodeError as e:
        raise RefdopError(f"{where}: corrupt results line ({e.msg}); move the file away or "
                          "choose another --out") from None
    if not isinstance(row, dict):
        raise RefdopError(f"{where}: a results line must be a JSON object, got "
                          f"{type(row).__name__}")
    for k, typ in REQUIRED.items():
        if k not in row:
            raise RefdopError(f"{where}: results line lacks the key {k!r}")
        if not isinstance(row[k], typ) or isinstance(row[k], bool):
            raise RefdopError(f"{where}: results key {k!r} must be a {typ.__name__}, got "
                              f"{row[k]!r}")
    if row["iteration"] < 1 or (iterations is not None and row["iteration"] > iterations):
        top = f", {iterations}]" if iterations is not None else ", ...]"
        raise RefdopError(f"{where}: iteration must be in [1{top}, got {row['iteration']}")
    for k in METRICS:
        if k not in row["metrics"]:
            raise RefdopError(f"{where}: results line lacks the metric {k!r}")
    if row["version"] != __version__:
        raise RefdopError(f"{where}: written by refdop {row['version']}, this is "
                          f"{__version__}; choose another --out")
    if row["digest"] != line_digest(row):
        raise RefdopError(f"{where}: the line does not match its digest (edited or damaged "
                          "after it was written); restore it, or delete it to recompute it")
    return row


@dataclass(frozen=True)
class Stored:
    """What a resume needs of one stored line: where it is, its digest, its metrics
    (all, or what `load(keep=...)` kept) and its wall time."""

    lineno: int
    digest: str
    metrics: dict
    seconds: float


class ResultsFile:
    """Append-only results.jsonl in an output directory."""

    def __init__(self, path: str):
        self.path = path
        self.dropped = False

    def load(self, expect: dict | None = None, keep: Callable[[dict], dict] | None = None,
             configs: dict[str, dict] | None = None
             ) -> dict[tuple[str, str, int], dict[int, Stored]]:
        """Stored lines by (task, algo, seed) and iteration. Raises on a corrupt file.

        expect: a sweep identity (refdop.storage.outdir.identity); every line must have its
        task, its config's shared keys and version. configs: algo -> the whole stored
        config of its runs (the shared keys and its own parameters), checked for the
        algorithms it names. keep: what to keep of each line's metrics (None: all), so
        that a long file does not fill the memory.

        A last line without its newline is the trace of a write that was killed half
        way: it is completed when it parses, and cut off otherwise (`self.dropped`).
        """
        runs: dict[tuple[str, str, int], dict[int, Stored]] = {}
        self.dropped = False
        if not os.path.lexists(self.path):
            return runs
        try:
            with open(self.path, "rb") as fh:
                data = fh.read()
        except OSError as exc:
            raise io_error(self.path, exc, "read") from None
        iterations = expect["config"].get("iterations") if expect else None
        try:
            text = data.decode("utf-8")
        except UnicodeDecodeError as e:
            raise RefdopError(f"{self.path}: not a results file (not UTF-8 text at byte "
                              f"{e.start}); move it away or choose another --out") from None
        del data
        lines = text.split("\n")
        del text
        tail = lines.pop()  # "" when the file ends with a newline
        if tail.strip():
            try:
                parse_line(tail, f"{self.path}:{len(lines) + 1}", iterations)
                lines.append(tail)
                self._repair(complete=True)
            except RefdopError:
                self._repair(complete=False)
                self.dropped = True
        for lineno, line in enumerate(lines, 1):
            if not line.strip():
                continue
            where = f"{self.path}:{lineno}"
            row = parse_line(line, where, iterations)
            if expect is not None:
                self._check_identity(row, expect, where, (configs or {}).get(row["algo"]))
            key = (row["task"], row["algo"], row["seed"])
            if row["iteration"] in runs.setdefault(key, {}):
                raise RefdopError(f"{where}: duplicate iteration {row['iteration']} of {key}")
            metrics = row["metrics"] if keep is None else keep(row["metrics"])
            runs[key][row["iteration"]] = Stored(lineno, row["digest"], metrics,
                                                 float(row["timing"].get("total", 0.0)))
            lines[lineno - 1] = ""  # read: let it go
        return runs

    @staticmethod
    def _check_identity(row: dict, expect: dict, where: str, whole: dict | None) -> None:
        if row["task"] != expect["task"]:
            raise RefdopError(f"{where}: a {row['task']} line in a {expect['task']} sweep; "
                              "choose another --out")
        shared = {k: row["config"].get(k) for k in expect["config"]}
        diff = first_difference(shared, expect["config"])
        if not diff and whole is not None:
            diff = first_difference(row["config"], whole)
        if diff:
            raise RefdopError(f"{where} was made with another config ({diff}); "
                              "choose another --out")

    def _repair(self, complete: bool) -> None:
        """End the file with a newline: add it after a whole last line, or cut a torn one."""
        try:
            with deferred_signals():
                if complete:
                    with open(self.path, "ab") as fh:
                        fh.write(b"\n")
                else:
                    with open(self.path, "r+b") as fh:
                        data = fh.read()
                        fh.truncate(data.rfind(b"\n") + 1)
        except OSError as exc:
            raise io_error(self.path, exc, "repair") from None

    def append(self, line: str) -> None:
        """Append one line and fsync it, so that an interruption loses nothing.

        The line goes out in one write, with SIGINT and SIGTERM held; should the write
        fail part way (a full disk), the file is cut back to its previous end, so no torn
        line is left, and the fault is one RefdopError line.
        """
        data = (line + "\n").encode("utf-8")
        with deferred_signals():
            try:
                fd = os.open(self.path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
            except OSError as exc:
                raise io_error(self.path, exc, "append to") from None
            try:
                end = os.lseek(fd, 0, os.SEEK_END)
                try:
                    written = os.write(fd, data)
                    if written != len(data):
                        raise OSError(28, os.strerror(28))  # a short write: the disk is full
                    os.fsync(fd)
                except OSError as exc:
                    try:
                        os.ftruncate(fd, end)
                    except OSError:
                        pass  # then load() drops the torn line on resume
                    raise io_error(self.path, exc, "append to") from None
            finally:
                os.close(fd)
