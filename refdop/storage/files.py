"""The one way refdop writes, appends to, locks and reads back its own files.

    write_atomic(path, data)     temporary file, fsync'd, renamed over `path`
    append_bytes(path, data)     one write at the end of `path`, fsync'd; cut back on failure
    lock(path, busy)             an exclusive advisory lock on `path` (created empty)
    read_bytes(path, limit)      the bytes of a regular file, None when it is absent

None of them follows a symbolic link, and none writes over anything but a regular file:
a link, a device, a FIFO or a directory where a file should be is refused in one line
(so a link planted in an output directory never lets a write land outside it, and
`--report /dev/full` is not replaced by a file). Every OSError becomes one RefdopError
line naming the file, the fault and what to do (`io_error`): a full disk, a read-only
file system, a missing permission. Writes that must not be torn by Ctrl-C or SIGTERM run
inside `deferred_signals()`, which holds the two signals until the write is done.
"""

from __future__ import annotations

import errno
import os
import signal
import stat
import threading
from contextlib import contextmanager

from refdop.errors import RefdopError

_ADVICE = {
    errno.ENOSPC: "the disk is full; free some space and run the same command to resume",
    errno.EDQUOT: "the disk quota is exceeded; free some space and run the same command to resume",
    errno.EISDIR: "it is a directory; move it away or choose another path",
    errno.ENOTDIR: "a file stands where a directory should be; choose another path",
    errno.EACCES: "it is not writable; make it writable or choose another path",
    errno.EPERM: "it is not writable; make it writable or choose another path",
    errno.EROFS: "the file system is read-only; choose another path",
    errno.ELOOP: "it is a symbolic link, which refdop does not follow; replace it with a "
                 "regular file or choose another path",
    errno.ENOENT: "a directory on the way is missing; choose another path",
    errno.ENAMETOOLONG: "the name is too long; choose a shorter path",
}
#: what a file that is not a regular file is, for the message
_KINDS = ((stat.S_ISDIR, "a directory"), (stat.S_ISLNK, "a symbolic link"),
          (stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device"),
          (stat.S_ISFIFO, "a FIFO"), (stat.S_ISSOCK, "a socket"))
_NOFOLLOW = getattr(os, "O_NOFOLLOW", 0)
_CLOEXEC = getattr(os, "O_CLOEXEC", 0)


def io_error(path, exc: OSError, verb: str = "write") -> RefdopError:
    """One line for an OSError on `path`: the fault and what to do about it."""
    what = exc.strerror or type(exc).__name__
    advice = _ADVICE.get(exc.errno, "check the file and run the same command to resume")
    return RefdopError(f"{path}: cannot {verb} ({what}); {advice}")


def kind(mode: int) -> str:
    return next((name for test, name in _KINDS if test(mode)), "not a regular file")


def not_regular(path, mode: int, verb: str = "write") -> RefdopError:
    return RefdopError(f"{path}: cannot {verb} (it is {kind(mode)}, not a regular file); "
                       "refdop writes regular files only: move it away or choose another path")


def _lstat(path, verb: str) -> os.stat_result | None:
    """lstat(path), None when nothing is there; one line for a bad path or an OSError."""
    try:
        return os.lstat(path)
    except FileNotFoundError:
        return None
    except ValueError:  # an embedded NUL byte
        raise RefdopError(f"{path!r}: not a valid path (it holds a NUL byte)") from None
    except OSError as exc:
        raise io_error(path, exc, verb) from None


def check_target(path, verb: str = "write") -> bool:
    """Refuse anything but a regular file (or nothing) at `path`; True when a file is there."""
    st = _lstat(path, verb)
    if st is not None and not stat.S_ISREG(st.st_mode):
        raise not_regular(path, st.st_mode, verb)
    return st is not None


def _open(path, flags: int, verb: str, mode: int = 0o644) -> int:
    """os.open without following a link; the descriptor of a regular file, or one line."""
    try:
        fd = os.open(path, flags | _NOFOLLOW | _CLOEXEC, mode)
    except ValueError:
        raise RefdopError(f"{path!r}: not a valid path (it holds a NUL byte)") from None
    except OSError as exc:
        if exc.errno == errno.ELOOP or (exc.errno == errno.EISDIR and os.path.islink(path)):
            raise io_error(path, OSError(errno.ELOOP, "a symbolic link"), verb) from None
        raise io_error(path, exc, verb) from None
    st = os.fstat(fd)
    if not stat.S_ISREG(st.st_mode):
        os.close(fd)
        raise not_regular(path, st.st_mode, verb)
    return fd


def _write_all(fd: int, data: bytes) -> None:
    view = memoryview(data)
    while view:
        n = os.write(fd, view)
        if n <= 0:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        view = view[n:]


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


def write_atomic(path, data: bytes) -> None:
    """Write `data` to `path` through a temporary file (<path>.tmp<pid>), fsync'd and
    renamed: `path` holds the old bytes or the new ones, never a part. Refuses a target
    that is not a regular file; one RefdopError line on any OSError."""
    path = os.fspath(path)
    check_target(path)
    tmp = f"{path}.tmp{os.getpid()}"
    with deferred_signals():
        try:
            if os.path.lexists(tmp):  # left by a killed write of a reused pid
                os.remove(tmp)
            fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | _NOFOLLOW | _CLOEXEC,
                         0o644)
            try:
                _write_all(fd, data)
                os.fsync(fd)
            finally:
                os.close(fd)
            check_target(path)  # nothing planted in the meantime
            os.replace(tmp, path)
        except OSError as exc:
            _remove_quietly(tmp)
            raise io_error(path, exc) from None
        except BaseException:
            _remove_quietly(tmp)
            raise


def append_bytes(path, data: bytes, verb: str = "append to") -> None:
    """Append `data` to `path` in one write and fsync it, with SIGINT and SIGTERM held.
    Should the write fail part way (a full disk), the file is cut back to its previous
    end, so no torn line is left, and the fault is one RefdopError line."""
    with deferred_signals():
        fd = _open(path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, verb)
        try:
            end = os.lseek(fd, 0, os.SEEK_END)
            try:
                written = os.write(fd, data)
                if written != len(data):
                    raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))  # a short write
                os.fsync(fd)
            except OSError as exc:
                try:
                    os.ftruncate(fd, end)
                except OSError:
                    pass  # then the reader drops the torn line on resume
                raise io_error(path, exc, verb) from None
        finally:
            os.close(fd)


def truncate(path, size: int) -> None:
    """Cut `path` to `size` bytes (a torn last line), with the signals held."""
    with deferred_signals():
        fd = _open(path, os.O_WRONLY, "repair")
        try:
            os.ftruncate(fd, size)
            os.fsync(fd)
        except OSError as exc:
            raise io_error(path, exc, "repair") from None
        finally:
            os.close(fd)


@contextmanager
def lock(path, busy: str):
    """Hold an exclusive advisory lock on `path` (POSIX flock), created empty if need be
    and never truncated or followed; `busy` is the line when another process holds it."""
    try:
        import fcntl
    except ImportError:  # no advisory locks on this platform: go ahead unlocked
        yield
        return
    fd = _open(path, os.O_RDWR | os.O_CREAT, "lock")
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            raise RefdopError(busy) from None
        yield
    finally:
        os.close(fd)


def read_bytes(path, limit: int, what: str) -> bytes | None:
    """The bytes of the regular file `path` (not followed if a link), None when absent;
    one line when it is larger than `limit` bytes or cannot be read."""
    if _lstat(path, "read") is None:
        return None
    fd = _open(path, os.O_RDONLY, "read")
    try:
        size = os.fstat(fd).st_size
        if size > limit:
            raise RefdopError(f"{path}: {size} bytes, more than a {what} may hold ({limit}); "
                              "move it away or choose another --out")
        chunks, left = [], size + 1
        while left > 0:
            block = os.read(fd, min(left, 1 << 24))
            if not block:
                break
            chunks.append(block)
            left -= len(block)
        data = b"".join(chunks)
        if len(data) > limit:
            raise RefdopError(f"{path}: more than a {what} may hold ({limit} bytes); "
                              "move it away or choose another --out")
        return data
    except OSError as exc:
        raise io_error(path, exc, "read") from None
    finally:
        os.close(fd)


def _remove_quietly(path) -> None:
    try:
        os.remove(path)
    except OSError:
        pass


def make_dirs(path, follow: bool = False, verb: str = "create") -> None:
    """Make the directory `path` (and its parents); refuse a file in its place, and a link
    unless `follow` (--out itself may be a link to where the user keeps it; a directory
    inside it may not)."""
    st = _lstat(path, verb)
    if st is not None:
        if stat.S_ISDIR(st.st_mode) or (follow and stat.S_ISLNK(st.st_mode)
                                         and os.path.isdir(path)):
            return
        raise RefdopError(f"{path}: cannot use it as a directory (it is {kind(st.st_mode)}); "
                          "refdop does not follow links inside --out: move it away or "
                          "choose another --out")
    try:
        os.makedirs(path, exist_ok=True)
    except ValueError:
        raise RefdopError(f"{path!r}: not a valid path (it holds a NUL byte)") from None
    except OSError as exc:
        raise io_error(path, exc, verb) from None
