"""results.jsonl: one JSON line per (task, algo, seed, iteration), appended and flushed.

Each line holds `task, algo, seed, iteration, metrics, timing, config, version`.
`metrics` is deterministic (two runs with one seed and config write identical
metrics); wall times live in `timing` only, so comparing runs is a matter of
dropping one key. Lines are written with sorted keys.

Resuming: `ResultsFile.load()` reads what a previous invocation wrote. A run whose
iterations are all present is skipped; an unfinished run is re-run from its seed
(runs are deterministic), its stored iterations are checked against the new ones
and kept, and only the missing ones are appended. Nothing written is lost.
"""

from __future__ import annotations

import json
import os
from typing import Any

from refdop import __version__
from refdop.errors import RefdopError

REQUIRED = {"task": str, "algo": str, "seed": int, "iteration": int, "metrics": dict,
            "timing": dict, "config": dict, "version": str}
METRICS = ("reward", "success", "states_explored", "states_new", "dataset")


def record_line(task: str, algo: str, seed: int, iteration: int, metrics: dict,
                timing: dict, config: dict) -> str:
    """The JSON text of one results line (no newline)."""
    return json.dumps(dict(task=task, algo=algo, seed=seed, iteration=iteration,
                           metrics=metrics, timing=timing, config=config,
                           version=__version__), sort_keys=True, allow_nan=False)


def parse_line(text: str, where: str) -> dict[str, Any]:
    """Parse and check one results line; `where` is 'path:line' for the error message."""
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
    if row["iteration"] < 1:
        raise RefdopError(f"{where}: iteration must be an integer >= 1, got {row['iteration']}")
    for k in METRICS:
        if k not in row["metrics"]:
            raise RefdopError(f"{where}: results line lacks the metric {k!r}")
    return row


class ResultsFile:
    """Append-only results.jsonl in an output directory."""

    def __init__(self, path: str):
        self.path = path

    def load(self) -> dict[tuple[str, str, int], dict[int, dict]]:
        """Stored rows by (task, algo, seed) and iteration. Raises on a corrupt file.

        A last line without its newline is the trace of a write that was killed half
        way: it is completed when it parses, and cut off otherwise (`self.dropped`).
        """
        runs: dict[tuple[str, str, int], dict[int, dict]] = {}
        self.dropped = False
        if not os.path.exists(self.path):
            return runs
        with open(self.path, "rb") as fh:
            data = fh.read()
        try:
            text = data.decode("utf-8")
        except UnicodeDecodeError as e:
            raise RefdopError(f"{self.path}: not a results file (not UTF-8 text at byte "
                              f"{e.start}); move it away or choose another --out") from None
        lines = text.split("\n")
        tail = lines.pop()  # "" when the file ends with a newline
        if tail.strip():
            try:
                parse_line(tail, f"{self.path}:{len(lines) + 1}")
                lines.append(tail)
                self._repair(data, complete=True)
            except RefdopError:
                self._repair(data, complete=False)
                self.dropped = True
        for lineno, line in enumerate(lines, 1):
            if not line.strip():
                continue
            row = parse_line(line, f"{self.path}:{lineno}")
            key = (row["task"], row["algo"], row["seed"])
            if row["iteration"] in runs.setdefault(key, {}):
                raise RefdopError(f"{self.path}:{lineno}: duplicate iteration "
                                  f"{row['iteration']} of {key}")
            runs[key][row["iteration"]] = row
        return runs

    def _repair(self, data: bytes, complete: bool) -> None:
        """End the file with a newline: add it after a whole last line, or cut a torn one."""
        if complete:
            with open(self.path, "ab") as fh:
                fh.write(b"\n")
        else:
            with open(self.path, "r+b") as fh:
                fh.truncate(data.rfind(b"\n") + 1)

    def append(self, line: str) -> None:
        """Append one line and flush it to disk, so an interruption loses nothing."""
        with open(self.path, "a", encoding="utf-8") as fh:
            fh.write(line + "\n")
            fh.flush()
            os.fsync(fh.fileno())


def config_mismatch(stored: dict, current: dict) -> str | None:
    """The first config key that differs, as 'key: stored vs current', or None."""
    for k in sorted(set(stored) | set(current)):
        if stored.get(k) != current.get(k):
            return f"{k}: {stored.get(k)!r} vs {current.get(k)!r}"
    return None
