"""An output directory holds one sweep: its identity, its lock, and its faults as one line.

    out = OutDir(path)
    with out.lock():                  # one sweep at a time
        out.claim(identity(task, config_dict, sim))   # manifest.json, written first
        out.clean_temps()             # what a killed write left behind
        ...

manifest.json (written once, before anything else, to a temporary name and renamed):

    format          "refdop-sweep"
    format_version  1
    task            "nav", "fetch" or "handover"
    config          refdop.config.to_dict(config), every key
    sim             the simulator's options (`sim_options`): class, noise, shapes, ...
    version         refdop.__version__
    digest          sha256 of the JSON of the five keys above (sorted keys, compact)

A sweep may add algorithms and seeds to its directory, but another task, config,
simulator or refdop version is refused with one line naming the first difference,
so that checkpoints and figures never overwrite another sweep's. (A manifest with
nothing else beside it, left by a sweep refused before its first result, e.g. for
its memory, is replaced.) A directory
without a manifest is adopted only when nothing but a results.jsonl of the same
sweep is in it (refdop.storage.results checks every line).

Every OSError of a write becomes one RefdopError line that names the file and the
fault (`io_error`): a full disk, a directory where a file should be, a read-only
file. Writes that must not be torn by Ctrl-C or SIGTERM run inside
`deferred_signals()`, which holds the two signals until the write is done.
"""

from __future__ import annotations

import errno
import hashlib
import json
import os
import re
import signal
import threading
from contextlib import contextmanager

from refdop import __version__
from refdop.errors import RefdopError

MANIFEST = "manifest.json"
FORMAT = "refdop-sweep"
FORMAT_VERSION = 1
IDENTITY = ("task", "config", "sim", "version")
#: files of a sweep that a foreign directory must not hold
SWEEP_FILES = re.compile(r"^(figure\.png|qnet-seed\d+\.npz(\.sha256)?)$")
#: temporary names of atomic writes: <name>.tmp<pid>
TEMP = re.compile(r"^.+\.tmp\d+$")

_ADVICE = {
    errno.ENOSPC: "the disk is full; free some space and run the same command to resume",
    errno.EDQUOT: "the disk quota is exceeded; free some space and run the same command to resume",
    errno.EISDIR: "it is a directory; move it away or choose another --out",
    errno.ENOTDIR: "a file stands where a directory should be; choose another --out",
    errno.EACCES: "it is not writable; make it writable or choose another --out",
    errno.EPERM: "it is not writable; make it writable or choose another --out",
    errno.EROFS: "the file system is read-only; choose another --out",
}


def io_error(path: str, exc: OSError, verb: str = "write") -> RefdopError:
    """One line for an OSError on `path`: the fault and what to do about it."""
    what = exc.strerror or type(exc).__name__
    advice = _ADVICE.get(exc.errno, "check the file and run the same command to resume")
    return RefdopError(f"{path}: cannot {verb} ({what}); {advice}")


def digest_of(content: dict) -> str:
    """sha256 (hex) of content's JSON: sorted keys, no spaces, no NaN (a canonical text)."""
    text = json.dumps(content, sort_keys=True, separators=(",", ":"), allow_nan=False)
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


@contextmanager
def deferred_signals():
    """Hold SIGINT and SIGTERM until the block ends, then let the first one act, so that
    a write is never torn by them. The handlers are swapped rather than the signals
    masked: a mask holds a signal for one thread only, and the kernel may hand it to
    another (tqdm's monitor, a BLAS thread). Only on the main thread; elsewhere a no-op."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    caught: list[int] = []

    def hold(signum, frame):
        caught.append(signum)

    old = {sig: signal.signal(sig, hold) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for sig, handler in old.items():
            signal.signal(sig, handler if handler is not None else signal.SIG_DFL)
        if caught:
            handler = old[caught[0]]
            if callable(handler):  # e.g. KeyboardInterrupt, or the CLI's SIGTERM handler
                handler(caught[0], None)
            elif handler != signal.SIG_IGN:
                signal.raise_signal(caught[0])


def write_atomic(path: str, data: bytes) -> None:
    """Write `data` to `path` through a temporary file, fsync'd and renamed: `path` holds
    the old bytes or the new ones, never a part. One RefdopError line on an OSError."""
    tmp = f"{path}.tmp{os.getpid()}"
    with deferred_signals():
        try:
            with open(tmp, "wb") as fh:
                fh.write(data)
                fh.flush()
                os.fsync(fh.fileno())
            os.replace(tmp, path)
        except OSError as exc:
            _remove_quietly(tmp)
            raise io_error(path, exc) from None


def _remove_quietly(path: str) -> None:
    try:
        os.remove(path)
    except OSError:
        pass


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
            return f"{k}: {stored.get(k)!r} vs {current.get(k)!r}"
    return None


class OutDir:
    """The output directory of one sweep (see the module docstring)."""

    def __init__(self, path: str):
        self.path = path

    def file(self, name: str) -> str:
        return os.path.join(self.path, name)

    # --- one sweep at a time --------------------------------------------------------------
    @contextmanager
    def lock(self):
        """Hold an exclusive lock on <out>/.lock (POSIX): two sweeps must not share a directory."""
        try:
            import fcntl
        except ImportError:  # no advisory locks on this platform: go ahead unlocked
            yield
            return
        path = self.file(".lock")
        try:
            fh = open(path, "w", encoding="utf-8")  # noqa: SIM115 (held for the whole block)
        except OSError as exc:
            raise io_error(path, exc, "open") from None
        with fh:
            try:
                fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:
                raise RefdopError(f"another refdop run is writing to {self.path!r}; "
                                  "wait for it or choose another --out") from None
            yield

    # --- identity -------------------------------------------------------------------------
    def read_manifest(self) -> dict | None:
        """The stored identity, checked against its digest; None when there is none."""
        path = self.file(MANIFEST)
        if not os.path.lexists(path):
            return None
        try:
            with open(path, encoding="utf-8") as fh:
                m = json.load(fh)
        except OSError as exc:
            raise io_error(path, exc, "read") from None
        except (ValueError, UnicodeDecodeError):
            raise RefdopError(f"{path}: not a refdop manifest (not JSON); move the directory "
                              "away or choose another --out") from None
        if not isinstance(m, dict) or m.get("format") != FORMAT:
            raise RefdopError(f"{path}: not a refdop manifest (no format {FORMAT!r}); "
                              "choose another --out")
        if m.get("format_version") != FORMAT_VERSION:
            raise RefdopError(f"{path}: unknown format_version {m.get('format_version')!r}; "
                              f"this refdop reads {FORMAT_VERSION}")
        if any(k not in m for k in IDENTITY) or \
                m.get("digest") != digest_of({k: m[k] for k in IDENTITY}):
            raise RefdopError(f"{path}: does not match its digest (edited or damaged); "
                              "restore it or choose another --out")
        return {k: m[k] for k in IDENTITY}

    def write_manifest(self, ident: dict) -> None:
        m = {"format": FORMAT, "format_version": FORMAT_VERSION, **ident,
             "digest": digest_of(ident)}
        write_atomic(self.file(MANIFEST), (json.dumps(m, sort_keys=True, indent=1) + "\n")
                     .encode("utf-8"))

    def refuse_other(self, stored: dict, ident: dict) -> None:
        """One line naming the first difference between the stored identity and this one."""
        where = f"--out {self.path!r}"
        if stored["task"] != ident["task"]:
            raise RefdopError(f"{where} holds a {stored['task']} sweep, and this is "
                              f"{ident['task']}; choose another --out")
        if stored["version"] != ident["version"]:
            raise RefdopError(f"{where} was written by refdop {stored['version']}, this is "
                              f"{ident['version']}; choose another --out")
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
        stored = self.read_manifest()
        if stored == ident:
            return False
        if stored is not None and self._holds_work():
            self.refuse_other(stored, ident)
        if stored is not None:  # a sweep that stopped before its first result: replace it
            self.write_manifest(ident)
            return True
        foreign = sorted(n for n in self._names() if SWEEP_FILES.match(n))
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
        return any(SWEEP_FILES.match(n) for n in self._names())

    # --- housekeeping ---------------------------------------------------------------------
    def _names(self) -> list[str]:
        try:
            return os.listdir(self.path)
        except OSError as exc:
            raise io_error(self.path, exc, "list") from None

    def clean_temps(self) -> list[str]:
        """Remove what killed atomic writes left (<name>.tmp<pid>); called under the lock,
        so no live sweep is writing them. Returns the names removed."""
        gone = []
        for name in self._names():
            if TEMP.match(name) and os.path.isfile(self.file(name)):
                try:
                    os.remove(self.file(name))
                    gone.append(name)
                except OSError as exc:
                    raise io_error(self.file(name), exc, "remove") from None
        return sorted(gone)

    def check_files(self, names) -> None:
        """Refuse, before any work, a directory (or other non-file) where a file will go."""
        for name in names:
            path = self.file(name)
            if os.path.lexists(path) and not os.path.isfile(path):
                raise io_error(path, IsADirectoryError(errno.EISDIR, "Is a directory")
                               if os.path.isdir(path) else OSError(errno.EINVAL, "not a file"))
