"""The oracle's files, handled defensively: paths confined to their directory, .npy files
read header first, JSON read with a size bound, directories written whole or not at all.

    inside(root, rel)        root/rel, refused unless it resolves (symlinks followed) inside root
    npy_header(path)         (shape, dtype, ...) of a .npy file, checked against its size
    npy_data(header)         the array, read only after the header was accepted
    read_json(path)          a JSON document: a regular file, bounded, no NaN or Infinity
    Staged(root, marker)     writes a directory into a staging directory inside it, then moves
                             the files into place; a failure (a full disk, a read-only
                             directory) leaves what was there untouched

Every refusal is an OracleError with one line that names the path (the CLI exits 2).
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import pathlib
import shutil
import stat
import tempfile
from dataclasses import dataclass

import numpy as np

from refdop.errors import RefdopError

NPY_MAGIC = b"\x93NUMPY"
ZIP_MAGIC = b"PK\x03\x04"
MAX_JSON_BYTES = 64 * 2**20  # a suite's manifest is about 1 MB
ALLOWED_DTYPES = ("bool", "int8", "int16", "int32", "int64", "uint8", "uint16", "uint32",
                  "uint64", "float16", "float32", "float64")


class OracleError(RefdopError):
    """A missing, malformed, unsafe or wrong-version oracle file (the CLI exits 2)."""


def inside(root, rel, what: str) -> pathlib.Path:
    """root / rel, resolved; OracleError unless rel is a relative path that stays inside root
    once every symlink is followed."""
    if (not isinstance(rel, str) or not rel or rel.startswith(("/", "~")) or "\\" in rel
            or "\0" in rel or ".." in pathlib.PurePosixPath(rel).parts):
        raise OracleError(f"{root}: {what}: {rel!r} is not a relative path inside the directory "
                          f"(no '..', no absolute path)")
    base = pathlib.Path(root).resolve()
    path = (base / rel).resolve()
    if path != base and base not in path.parents:
        raise OracleError(f"{pathlib.Path(root) / rel}: {what} resolves to {path}, outside "
                          f"{base}; refused")
    return path


def _regular(path: pathlib.Path, what: str) -> os.stat_result:
    try:
        st = path.stat()
    except FileNotFoundError:
        raise OracleError(f"{path}: no such file ({what})") from None
    except OSError as e:
        raise OracleError(f"{path}: cannot read ({what}): {e.strerror}") from None
    if not stat.S_ISREG(st.st_mode):
        raise OracleError(f"{path}: not a regular file ({what})")
    return st


@dataclass(frozen=True)
class NpyHeader:
    path: pathlib.Path
    shape: tuple[int, ...]
    dtype: np.dtype
    fortran: bool
    offset: int


def npy_header(path: pathlib.Path, what: str) -> NpyHeader:
    """The header of a .npy file (NumPy format 1.0 or 2.0), checked: the magic, an allowed
    dtype (bool, integers, float16/32/64), and a data size equal to what the header declares.
    Reads no data."""
    st = _regular(path, what)
    try:
        with open(path, "rb") as f:
            magic = f.read(8)
            if magic.startswith(ZIP_MAGIC):
                raise OracleError(f"{path}: a zip archive (.npz?), not a .npy file ({what})")
            if len(magic) < 8 or not magic.startswith(NPY_MAGIC):
                raise OracleError(f"{path}: not a .npy file: no NUMPY magic ({what})")
            version = (magic[6], magic[7])
            f.seek(0)
            np.lib.format.read_magic(f)
            if version == (1, 0):
                shape, fortran, dtype = np.lib.format.read_array_header_1_0(f)
            elif version == (2, 0):
                shape, fortran, dtype = np.lib.format.read_array_header_2_0(f)
            else:
                raise OracleError(f"{path}: not a readable .npy file ({what}: format "
                                  f"version {version[0]}.{version[1]}, not 1.0 or 2.0)")
            offset = f.tell()
    except OracleError:
        raise
    except (ValueError, OSError, EOFError, SyntaxError) as e:
        text = str(e).splitlines()[0] if str(e) else type(e).__name__
        raise OracleError(f"{path}: not a readable .npy file ({what}: {text})") from None
    if dtype.name not in ALLOWED_DTYPES or dtype.fields is not None:
        raise OracleError(f"{path}: dtype {dtype} is not allowed ({what}); use one of "
                          f"bool, int8..int64, uint8..uint64, float16, float32, float64")
    nbytes = math.prod(shape) * dtype.itemsize
    if st.st_size - offset != nbytes:
        raise OracleError(f"{path}: holds {st.st_size - offset} bytes of data, its header "
                          f"declares shape {list(shape)} of {dtype} = {nbytes} bytes ({what})")
    return NpyHeader(path, tuple(int(d) for d in shape), dtype, bool(fortran), offset)


def npy_data(h: NpyHeader) -> np.ndarray:
    """The array of an accepted header (its size was checked by `npy_header`)."""
    with open(h.path, "rb") as f:
        f.seek(h.offset)
        a = np.fromfile(f, dtype=h.dtype, count=math.prod(h.shape))
    return a.reshape(h.shape, order="F" if h.fortran else "C")


def sha256(path: pathlib.Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(2**20), b""):
            h.update(block)
    return h.hexdigest()


def _no_constant(name: str):
    raise ValueError(f"{name} is not a JSON number")


def read_json(path: pathlib.Path, what: str, sha256: bool = False):
    """A JSON document from a regular file of at most MAX_JSON_BYTES; NaN and Infinity
    (which Python's json accepts) are refused. With sha256, (document, the sha256 hex of
    the bytes it was parsed from)."""
    st = _regular(path, what)
    if st.st_size > MAX_JSON_BYTES:
        raise OracleError(f"{path}: {st.st_size} bytes; a {what} is at most {MAX_JSON_BYTES}")
    try:
        raw = path.read_bytes()
        doc = json.loads(raw, parse_constant=_no_constant)
        return (doc, hashlib.sha256(raw).hexdigest()) if sha256 else doc
    except json.JSONDecodeError as e:
        raise OracleError(f"{path}: not valid JSON ({e.msg} at position {e.pos})") from None
    except (UnicodeDecodeError, ValueError, RecursionError) as e:
        text = str(e).splitlines()[0] if str(e) else type(e).__name__
        raise OracleError(f"{path}: not valid JSON ({text})") from None


def dumps(obj) -> str:
    return json.dumps(obj, indent=1, allow_nan=False) + "\n"


def check_target(root, marker: str, kind: str | None = None) -> pathlib.Path:
    """The directory a command will write, checked before any work: a non-empty path that
    is a directory or does not exist yet; when it exists and holds anything, it must be a
    directory of this kind (with a regular `marker` file, whose JSON `kind`, if readable,
    is `kind`), so that nothing else is replaced."""
    if not isinstance(root, str | os.PathLike) or not str(root).strip():
        raise OracleError(f"the output directory must be a non-empty path, got {str(root)!r}")
    p = pathlib.Path(root)
    if p.exists() and not p.is_dir():
        raise OracleError(f"{p}: not a directory; give a new or an existing oracle directory")
    m = p / marker
    if m.is_symlink() or (m.exists() and not m.is_file()):
        raise OracleError(f"{m}: not a regular file (a symlink or a device); refusing to "
                          f"replace it")
    if p.is_dir() and not m.exists() and any(p.iterdir()):
        raise OracleError(f"{p}: not empty and holds no {marker}; refusing to write into it "
                          f"(give a new directory)")
    if kind is not None and m.is_file():
        try:
            old = read_json(m, marker).get("kind", kind)
        except (OracleError, AttributeError):
            old = kind  # an unreadable manifest is replaced
        if old != kind:
            raise OracleError(f"{m}: holds {old!r}, not {kind!r}; refusing to replace it "
                              f"(give another directory)")
    return p


class Staged:
    """Write the files of directory `root` into a staging directory inside it, then move them
    into place with `commit` (the marker file last); `abort`, or any error, removes the
    staging directory and leaves `root` as it was. OSError becomes a one-line OracleError."""

    def __init__(self, root, marker: str, kind: str | None = None):
        self.root = check_target(root, marker, kind)
        self.marker = marker
        try:
            self.root.mkdir(parents=True, exist_ok=True)
            self.stage = pathlib.Path(tempfile.mkdtemp(prefix=".staging-", dir=self.root))
        except OSError as e:
            raise OracleError(f"{self.root}: cannot write: {e.strerror}") from None
        self.files: list[str] = []

    def path(self, rel: str) -> pathlib.Path:
        """Where to write `rel` now (inside the staging directory); rel is recorded."""
        inside(self.root, rel, "output file")
        p = self.stage / rel
        try:
            p.parent.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise self._failed(e) from None
        self.files.append(rel)
        return p

    def save_npy(self, rel: str, a: np.ndarray) -> dict:
        """Write one array as .npy (C order, little-endian); its dtype, shape and sha256."""
        a = np.asarray(a, order="C")  # (ascontiguousarray would make a 0-d array 1-d)
        if a.dtype.byteorder == ">":
            a = a.astype(a.dtype.newbyteorder("<"))
        p = self.path(rel)
        try:
            np.save(p, a, allow_pickle=False)
        except OSError as e:
            raise self._failed(e) from None
        return {"dtype": a.dtype.name, "shape": list(a.shape), "sha256": sha256(p)}

    def write_text(self, rel: str, text: str) -> None:
        p = self.path(rel)
        try:
            p.write_text(text)
        except OSError as e:
            raise self._failed(e) from None

    def _failed(self, e: OSError) -> OracleError:
        self.abort()
        return OracleError(f"{self.root}: cannot write: {e.strerror or e}; nothing was replaced")

    def commit(self, stale: tuple[str, ...] = ()) -> None:
        """Move every staged file into place, the marker last; then remove the `stale` files
        (those of the previous contents that were not rewritten) and emptied directories."""
        order = sorted(self.files, key=lambda r: (r == self.marker, r))
        try:
            for rel in order:
                dest = inside(self.root, rel, "output file")
                dest.parent.mkdir(parents=True, exist_ok=True)
                os.replace(self.stage / rel, dest)
            for rel in sorted(set(stale) - set(self.files)):
                dest = inside(self.root, rel, "old file")
                if dest.is_file() and not dest.is_symlink():
                    dest.unlink()
                    for d in dest.parents:
                        if d == self.root or not d.is_dir() or any(d.iterdir()):
                            break
                        d.rmdir()
        except OSError as e:
            raise OracleError(f"{self.root}: cannot move the written files into place: "
                              f"{e.strerror}; run the command again") from None
        finally:
            self.abort()

    def abort(self) -> None:
        shutil.rmtree(self.stage, ignore_errors=True)

    def __enter__(self) -> Staged:
        return self

    def __exit__(self, *exc) -> None:
        self.abort()  # after commit, or on any error: the staging directory goes


def write_file(path, text: str) -> None:
    """Write one text file atomically (a temporary file, then a rename); one-line errors."""
    if not str(path).strip():
        raise OracleError("the output file must be a non-empty path")
    p = pathlib.Path(path)
    if p.is_dir() or (p.exists() and not p.is_file()) or p.is_symlink():
        raise OracleError(f"{p}: not a regular file; refusing to replace it")
    tmp = None
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{p.name}.", dir=p.parent if str(p.parent) else ".")
        with os.fdopen(fd, "w") as f:
            f.write(text)
        os.replace(tmp, p)
    except OSError as e:
        if tmp is not None and os.path.exists(tmp):
            os.unlink(tmp)
        raise OracleError(f"{p}: cannot write: {e.strerror}") from None
