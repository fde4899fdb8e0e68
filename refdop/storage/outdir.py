"""An output directory holds one sweep: its identity, its lock, and its faults as one line.

    out = OutDir(path)
    with out.lock():                  # one sweep at a time
        out.claim(identity(task, config_dict, sim))   # manifest.json, written first
        out.clean_temps()             # what a killed write left behind
        ...

The same class holds a reproduction's directory (refdop.reproduce.store): the lock, the
temporary files, the checks of the files it will write, and the manifest's frame
(`read_manifest`, `write_manifest`) are this module's, for both.

manifest.json of a sweep (written once, before anything else, to a temporary name and
renamed):

    format          "refdop-sweep"
    format_version  1
    task            "nav", "fetch" or "handover"
    config          refdop.config.to_dict(config), every key
    sim             the simulator's options (`sim_options`): class, noise, shapes, ...
    version         refdop.__version__
    digest          sha256 of the JSON of the four keys above (sorted keys, compact)

Read back, a manifest is checked in this order: a regular file of at most MANIFEST_BYTES,
JSON within refdop.storage.jsonio's bounds, its format and format_version, its digest,
and last its fields (refdop.storage.schema.sweep_identity), each failure one line.

A sweep may add algorithms and seeds to its directory, but another task, config,
simulator or refdop version is refused with one line naming the first difference,
so that checkpoints and figures never overwrite another sweep's. (A manifest with
nothing else beside it, left by a sweep refused before its first result, e.g. for
its memory, is replaced.) A directory without a manifest is adopted only when nothing
but a results.jsonl of the same sweep is in it (refdop.storage.results checks every line).

No file of the directory is followed if it is a symbolic link, and none is written
unless it is a regular file (refdop.storage.files): `check_files` refuses, before any
work, a link, a directory or a device where a file will go.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
from collections.abc import Callable

from refdop import __version__
from refdop.errors import RefdopError
from refdop.storage import jsonio, schema
from refdop.storage.files import (  # noqa: F401 (re-exported: the one writer of refdop's files)
    check_target,
    deferred_signals,
    io_error,
    lock,
    make_dirs,
    read_bytes,
    write_atomic,
)

MANIFEST = "manifest.json"
MANIFEST_BYTES = 16 * 2**20
FORMAT = "refdop-sweep"
FORMAT_VERSION = 1
IDENTITY = ("task", "config", "sim", "version")
#: files of a sweep that a foreign directory must not hold
SWEEP_FILES = re.compile(r"^(figure\.png|qnet-seed\d+\.npz(\.sha256)?)$")
#: temporary names of atomic writes: <name>.tmp<pid>
TEMP = re.compile(r"^.+\.tmp\d+$")


def digest_of(content) -> str:
    """sha256 (hex) of content's JSON: sorted keys, no spaces, no NaN (a canonical text)."""
    text = json.dumps(content, sort_keys=True, separators=(",", ":"), allow_nan=False)
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def _option(v):
    """An attribute of a simulator as JSON: small values as they are, sequences and arrays
    of more than 64 items by their length or shape and sha256, other objects by type."""
    if isinstance(v, (str, int, float, bool)) or v is None:
        return v
    if isinstance(v, (tuple, list)):
        items = [_option(x) for x in v]
        return items if len(items) <= 64 else {"len": len(items), "sha256": digest_of(items)}
    if hasattr(v, "dtype") and hasattr(v, "tobytes"):  # NumPy arrays and scalars
        if v.size <= 64:
            return v.tolist()
        return {"shape": list(v.shape), "dtype": str(v.dtype),
                "sha256": hashlib.sha256(v.tobytes()).hexdigest()}
    if isinstance(v, type) or hasattr(v, "names"):  # e.g. np.dtype
        return str(v)
    return type(v).__qualname__


def sim_options(sim) -> dict:
    """What the simulator was built with, as JSON: its class and every public data
    attribute (noise, shapes, targets, the reward reading, lattice tables by digest),
    read right after it was built."""
    cls = type(sim)
    opts = {"class": f"{cls.__module__}:{cls.__qualname__}", "name": sim.name,
            "n_actions": int(sim.n_actions)}
    for name, v in sorted(vars(sim).items()):
        if not name.startswith("_") and not callable(v):
            opts[name] = _option(v)
    return json.loads(json.dumps(opts, sort_keys=True))


def identity(task: str, config: dict, sim) -> dict:
    """The identity of a sweep: task, full config, simulator options, refdop version."""
    return {"task": task, "config": json.loads(json.dumps(config, sort_keys=True)),
            "sim": sim_options(sim), "version": __version__}


def first_difference(stored: dict, current: dict) -> str | None:
    """The first key whose value differs, as 'key: stored vs current', or None."""
    for k in sorted(set(stored) | set(current)):
        if stored.get(k) != current.get(k):
            return f"{k}: {schema.short(stored.get(k))} vs {schema.short(current.get(k))}"
    return None


class OutDir:
    """The output directory of one sweep or reproduction (see the module docstring)."""

    def __init__(self, path: str):
        self.path = path

    def file(self, name: str) -> str:
        return os.path.join(self.path, name)

    # --- one writer at a time -------------------------------------------------------------
    def lock(self):
        """An exclusive lock on <out>/.lock: two sweeps must not share a directory."""
        return lock(self.file(".lock"), f"another refdop run is writing to {self.path!r}; "
                                        "wait for it or choose another --out")

    def make(self, *subdirs: str) -> None:
        """Make the directory (it may be a link to one) and its subdirectories (not links)."""
        make_dirs(self.path, follow=True)
        for sub in subdirs:
            make_dirs(self.file(sub))

    # --- the manifest's frame ---------------------------------------------------------------
    def read_manifest(self, fmt: str = FORMAT, version: int = FORMAT_VERSION,
                      digested: tuple[str, ...] = IDENTITY,
                      check: Callable[[dict, str], object] | None = None) -> dict | None:
        """The stored manifest (every key), checked (the module docstring); None when
        there is none. `digested`: the keys its digest covers; `check(m, path)`: the
        fields' schema, run after the digest matched."""
        path = self.file(MANIFEST)
        data = read_bytes(path, MANIFEST_BYTES, "manifest")
        if data is None:
            return None
        try:
            m = jsonio.loads(jsonio.decode(data, path), path)
        except jsonio.NotJSON:
            raise RefdopError(f"{path}: not a refdop manifest (not JSON); move the directory "
                              "away or choose another --out") from None
        if not isinstance(m, dict) or m.get("format") != fmt:
            raise RefdopError(f"{path}: not a {fmt} manifest (no format {fmt!r}); "
                              "choose another --out")
        if not schema.is_int(m.get("format_version")) or m["format_version"] != version:
            raise RefdopError(f"{path}: format_version {schema.short(m.get('format_version'))}"
                              f" is not the one this refdop reads ({version}); choose another "
                              "--out")
        missing = [k for k in (*digested, "digest") if k not in m]
        if missing:
            raise RefdopError(f"{path}: field {missing[0]} is missing; restore it or choose "
                              "another --out")
        schema.only(m, (*digested, "format", "format_version", "digest"), path, "the manifest")
        if m["digest"] != digest_of({k: m[k] for k in digested}):
            raise RefdopError(f"{path}: does not match its digest (edited or damaged); "
                              "restore it or choose another --out")
        if check is not None:
            check(m, path)
        return m

    def write_manifest(self, body: dict, fmt: str = FORMAT, version: int = FORMAT_VERSION,
                       digested: tuple[str, ...] = IDENTITY) -> None:
        m = {"format": fmt, "format_version": version, **body,
             "digest": digest_of({k: body[k] for k in digested})}
        write_atomic(self.file(MANIFEST), (jsonio.dumps(m, indent=1) + "\n").encode("utf-8"))

    # --- a sweep's identity -----------------------------------------------------------------
    def read_identity(self) -> dict | None:
        """The stored identity of a sweep, or None when there is none."""
        m = self.read_manifest(check=lambda m, path: schema.sweep_identity(m, path))
        return None if m is None else {k: m[k] for k in IDENTITY}

    def refuse_other(self, stored: dict, ident: dict) -> None:
        """One line naming the first difference between the stored identity and this one."""
        where = f"--out {self.path!r}"
        if stored["task"] != ident["task"]:
            raise RefdopError(f"{where} holds a {stored['task']} sweep, and this is "
                              f"{ident['task']}; choose another --out")
        if stored["version"] != ident["version"]:
            raise RefdopError(f"{where} was written by refdop {stored['version'][:60]}"
                              f", this is {ident['version']}; choose another --out")
        diff = first_difference(stored["config"], ident["config"])
        if diff:
            raise RefdopError(f"{where} holds a sweep made with another config ({diff}); "
                              "choose another --out")
        diff = first_difference(stored["sim"], ident["sim"])
        if diff:
            raise RefdopError(f"{where} holds a sweep made with other simulator options "
                              f"({diff}); choose another --out")

    def claim(self, ident: dict, adopt=None) -> bool:
        """Make sure this directory holds the sweep `ident`, writing the manifest first.

        Without a manifest, `adopt()` (which reads and checks results.jsonl against ident,
        raising on any mismatch) decides whether the directory's results are this sweep's;
        any other sweep file refuses it. Returns True when the manifest was written now.
        """
        stored = self.read_identity()
        if stored == ident:
            return False
        if stored is not None and self._holds_work():
            self.refuse_other(stored, ident)
        if stored is not None:  # a sweep that stopped before its first result: replace it
            self.write_manifest(ident)
            return True
        foreign = sorted(n for n in self.names() if SWEEP_FILES.match(n))
        if foreign:
            raise RefdopError(f"--out {self.path!r} holds {foreign[0]} but no {MANIFEST}: "
                              "files of another sweep; choose another --out")
        if adopt is not None:
            adopt()
        self.write_manifest(ident)
        return True

    def _holds_work(self) -> bool:
        """Whether anything but the manifest and the lock is worth keeping here: a results
        line or a sweep file (checkpoint, figure)."""
        results = self.file("results.jsonl")
        if os.path.lexists(results) and (not os.path.isfile(results)
                                         or os.path.getsize(results) > 0):
            return True
        return any(SWEEP_FILES.match(n) for n in self.names())

    # --- housekeeping ---------------------------------------------------------------------
    def names(self, sub: str = "") -> list[str]:
        folder = self.file(sub) if sub else self.path
        try:
            return os.listdir(folder)
        except FileNotFoundError:
            return []
        except OSError as exc:
            raise io_error(folder, exc, "list") from None

    def clean_temps(self, *subdirs: str) -> list[str]:
        """Remove what killed atomic writes left (<name>.tmp<pid>) here and in `subdirs`;
        called under the lock, so no live writer owns them. Returns the names removed."""
        gone = []
        for sub in ("", *subdirs):
            for name in self.names(sub):
                path = os.path.join(self.file(sub) if sub else self.path, name)
                if TEMP.match(name) and os.path.isfile(path) and not os.path.islink(path):
                    try:
                        os.remove(path)
                        gone.append(os.path.join(sub, name) if sub else name)
                    except OSError as exc:
                        raise io_error(path, exc, "remove") from None
        return sorted(gone)

    def check_files(self, names) -> None:
        """Refuse, before any work, anything but a regular file (a link, a directory, a
        device) where one of these files will be written or locked."""
        for name in names:
            check_target(self.file(name), "write" if name != ".lock" else "lock")
