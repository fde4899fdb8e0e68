"""results.jsonl: one JSON line per (task, algo, seed, iteration), appended and fsync'd.

Each line holds `task, algo, seed, iteration, metrics, timing, config, version, digest`
(the schema, field by field: refdop.storage.schema). `metrics` is deterministic (two
runs with one seed and config write identical metrics); wall times live in `timing`
only, so comparing runs is a matter of dropping one key. Lines are written with sorted
keys.

`digest` is the sha256 of the line's deterministic content (every key but `timing`
and `digest`, as canonical JSON: refdop.storage.outdir.digest_of), so that a line edited
after it was written is caught on resume, naming file:line. Two runs with one seed
and config write the same digests.

A line is made once (`make_record`), as a `Record` that carries its text, its digest
and its metrics, and is never parsed again by the process that made it.

Resuming: `ResultsFile.load()` reads what a previous invocation wrote. A run whose
iterations are all present is skipped; an unfinished run is re-run from its seed
(runs are deterministic), its stored iterations are checked against the new ones
(by digest) and kept, and only the missing ones are appended. Nothing written is lost.
A last line without its newline is the trace of a write that a kill interrupted: it
is cut off when it does not parse as JSON; when it does, it is a complete line and is
checked like every other (a complete line that fails its digest is reported, never
recomputed).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from refdop import __version__
from refdop.errors import RefdopError
from refdop.storage import jsonio, schema
from refdop.storage.files import append_bytes, read_bytes, truncate
from refdop.storage.outdir import digest_of, first_difference

DIGESTED = ("task", "algo", "seed", "iteration", "metrics", "config", "version")
METRICS = schema.REQUIRED_METRICS
#: the largest results file read back (1,000 lines of about 3 kB each for the paper's grid)
MAX_BYTES = 2**30
MAX_LINE = 16 * 2**20


def line_digest(row: dict) -> str:
    """sha256 of the deterministic content of a results line (module docstring)."""
    return digest_of({k: row[k] for k in DIGESTED})


@dataclass(frozen=True)
class Record:
    """One results line as made: its key, its text (no newline), digest and metrics."""

    task: str
    algo: str
    seed: int
    iteration: int
    text: str
    digest: str
    metrics: dict
    seconds: float

    @property
    def key(self) -> tuple[str, str, int]:
        return (self.task, self.algo, self.seed)


def _normalised(x):
    """x as it reads back from JSON, without a round trip through the text: tuples become
    lists, NumPy scalars and arrays Python numbers and lists, keys strings."""
    if x is None or type(x) in (bool, str, int, float):
        return x
    for t in (bool, str, int, float):  # their subclasses (np.float64 is a float)
        if isinstance(x, t):
            return t(x)
    if isinstance(x, dict):
        return {str(k): _normalised(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_normalised(v) for v in x]
    if hasattr(x, "tolist"):  # NumPy scalars and arrays
        return _normalised(x.tolist())
    raise RefdopError(f"a results line cannot hold a {type(x).__name__} ({schema.short(x)})")


def make_record(task: str, algo: str, seed: int, iteration: int, metrics: dict,
                timing: dict, config: dict) -> Record:
    """The results line of one iteration, with its digest."""
    row = _normalised(dict(task=task, algo=algo, seed=seed, iteration=iteration,
                           metrics=metrics, timing=timing, config=config, version=__version__))
    row["digest"] = line_digest(row)
    return Record(task, algo, seed, iteration, jsonio.dumps(row), row["digest"],
                  row["metrics"], float(row["timing"].get("total", 0.0)))


def record_line(task: str, algo: str, seed: int, iteration: int, metrics: dict,
                timing: dict, config: dict) -> str:
    """The JSON text of one results line (no newline), with its digest."""
    return make_record(task, algo, seed, iteration, metrics, timing, config).text


def parse_line(text: str, where: str, iterations: int | None = None) -> dict[str, Any]:
    """Parse and check one results line; `where` is 'path:line' for the error message.

    The checks, in order: JSON within bounds, the fields (refdop.storage.schema), the
    refdop version, and last the digest.
    """
    if len(text) > MAX_LINE:
        raise RefdopError(f"{where}: a results line of {len(text)} characters, more than "
                          f"{MAX_LINE}; move the file away or choose another --out")
    try:
        row = jsonio.loads(text, where)
    except jsonio.NotJSON as e:
        raise jsonio.NotJSON(str(e).replace(": not JSON (", ": corrupt results line (", 1)
                             ) from None
    schema.results_line(row, where, iterations)
    if row["version"] != __version__:
        raise RefdopError(f"{where}: written by refdop {row['version'][:60]}, this is "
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

    def _lines(self) -> list[str]:
        """The file's complete lines; a torn last line (not JSON, no newline) is cut off."""
        data = read_bytes(self.path, MAX_BYTES, "results file")
        if data is None:
            return []
        size, text = len(data), jsonio.decode(data, self.path)
        del data
        lines = text.split("\n")
        del text
        tail = lines.pop()  # "" when the file ends with a newline
        if tail.strip():
            try:
                jsonio.loads(tail, f"{self.path}:{len(lines) + 1}")
            except jsonio.NotJSON:  # torn by a kill: what it held is recomputed
                truncate(self.path, size - len(tail.encode("utf-8")))
                self.dropped = True
            else:  # complete but for its newline: checked like any other line
                lines.append(tail)
                append_bytes(self.path, b"\n", "repair")
        return lines

    def load(self, expect: dict | None = None, keep: Callable[[dict], dict] | None = None,
             configs: dict[str, dict] | None = None
             ) -> dict[tuple[str, str, int], dict[int, Stored]]:
        """Stored lines by (task, algo, seed) and iteration. Raises on a corrupt file.

        expect: a sweep identity (refdop.storage.outdir.identity); every line must have its
        task, its config's shared keys and version. configs: algo -> the whole stored
        config of its runs (the shared keys and its own parameters), checked for the
        algorithms it names. keep: what to keep of each line's metrics (None: all), so
        that a long file does not fill the memory.
        """
        runs: dict[tuple[str, str, int], dict[int, Stored]] = {}
        self.dropped = False
        lines = self._lines()
        iterations = expect["config"].get("iterations") if expect else None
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
                                                 float(row["timing"]["total"]))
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

    def append(self, line: str) -> None:
        """Append one line and fsync it, so that an interruption loses nothing (a full
        disk cuts the file back to its previous end: refdop.storage.files.append_bytes)."""
        append_bytes(self.path, (line + "\n").encode("utf-8"))
