"""Where units of work run in local worker processes: the executor of refdop.run's seeds
and of refdop.reproduce on one machine (refdop.reproduce.cluster runs them on Dask).

An executor takes a module-level function and a list of items, and yields one
`Outcome` per item as it finishes, in completion order, to the client, which alone
writes files. A worker process that dies loses only the units it was running.

The local one (concurrent.futures.ProcessPoolExecutor): a dead worker breaks the pool,
so the pool is rebuilt and the units that were in flight are submitted again, each at
most `retries` times. Only `workers` units are in flight at once, so a unit that is
merely queued is never charged for another unit's crash. An exception raised by a unit
is its outcome (runs are deterministic: trying again would raise again). With
`messages=True`, a unit may `send()` payloads to the client while it runs (refdop.run's
seeds send each iteration's line), yielded as `Message`s. The workers die with their
client: on Linux the fork server asks the kernel for SIGKILL when the client dies, and
each worker for SIGKILL when the fork server dies (prctl PR_SET_PDEATHSIG; the fork
server would otherwise live on, as every worker holds its "client alive" pipe). Workers
ignore SIGINT (Ctrl-C reaches the whole process group; the client alone answers it),
and an interrupted client terminates them before it returns.
"""

from __future__ import annotations

import ctypes
import multiprocessing
import os
import queue as queues
import signal
import sys
from collections import Counter, deque
from collections.abc import Callable, Iterator
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from typing import Any

from refdop.errors import RefdopError

DEFAULT_RETRIES = 3
THREAD_VARS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


@dataclass(frozen=True)
class Outcome:
    """One finished item: its `value`, or `error` (one line) when it failed for good, with
    the exception `exc` the unit raised (None when its worker died)."""

    item: Any
    value: Any = None
    error: str | None = None
    exc: BaseException | None = None


@dataclass(frozen=True)
class Message:
    """What a running unit sent (`send`), as it was sent."""

    payload: Any


#: the queue to the client, in a worker process of an executor with messages
_CHANNEL = None
PR_SET_PDEATHSIG = 1


def _die_with_parent() -> None:
    """Ask Linux to SIGKILL this process when its parent dies (prctl PR_SET_PDEATHSIG)."""
    if not sys.platform.startswith("linux"):
        return
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
    except (OSError, AttributeError):
        return
    if os.getppid() == 1:  # the parent died before the request: go now
        os._exit(1)


#: set by a client before its fork server starts: the client's pid
CLIENT_VAR = "REFDOP_EXECUTOR_CLIENT"
if sys.platform.startswith("linux") and os.environ.get(CLIENT_VAR) == str(os.getppid()):
    # Imported by the fork server's preload, a direct child of the client: die with it.
    _die_with_parent()


def _init_worker(channel) -> None:
    """Every worker process's first act (module docstring)."""
    global _CHANNEL
    _die_with_parent()
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    _CHANNEL = channel


def send(payload) -> None:
    """From a unit running in a worker: hand `payload` to the client (a no-op elsewhere)."""
    if _CHANNEL is not None:
        _CHANNEL.put(payload)


def one_line(exc: BaseException) -> str:
    return " ".join(f"{type(exc).__name__}: {exc}".split())


#: what the fork server imports once, so that each worker process starts warm; this
#: module first, so that the fork server is bound to its client before the slow imports
PRELOAD = ["refdop.experiment.executors", "numpy", "numba", "refdop.experiment.unit",
           "refdop.experiment.harness",
           "refdop.algorithms.dop", "refdop.algorithms.uct", "sims.nav", "sims.fetch",
           "sims.handover"]


def _context():
    """Workers fork from a fork server (a clean single-threaded process, started once per
    client) rather than from the client, whose threads (progress bar, Dask) make a plain
    fork unsafe; the server preloads refdop, so a new pool starts in a fraction of a
    second. Where there is no fork server (Windows, macOS spawn default), spawn."""
    # The server and its workers inherit this environment: one BLAS thread each, fixed
    # before their NumPy loads (the tiny matmuls only lose from more threads).
    for var in THREAD_VARS:
        os.environ.setdefault(var, "1")
    os.environ[CLIENT_VAR] = str(os.getpid())
    if "forkserver" not in multiprocessing.get_all_start_methods():
        return multiprocessing.get_context("spawn")
    ctx = multiprocessing.get_context("forkserver")
    ctx.set_forkserver_preload(PRELOAD)
    return ctx


def start_fork_server() -> None:
    """Start the fork server now, so that its imports (PRELOAD) overlap what this process
    does before its first pool, which then forks at once. Nothing where there is none."""
    if _context().get_start_method() == "forkserver":
        from multiprocessing import forkserver

        forkserver.ensure_running()


MAX_WORKERS = 1024


def check_workers(workers) -> int:
    """--workers: an integer in [1, MAX_WORKERS]."""
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise RefdopError(f"--workers must be an integer >= 1, got {workers!r}")
    if workers > MAX_WORKERS:
        raise RefdopError(f"--workers must be an integer in [1, {MAX_WORKERS}], got {workers}")
    return workers


class LocalExecutor:
    """Units on `workers` local processes, forked from a preloaded fork server."""

    def __init__(self, workers: int | None = None, retries: int = DEFAULT_RETRIES):
        if workers is None:
            workers = os.cpu_count() or 1
        self.workers, self.retries = check_workers(workers), retries

    def describe(self) -> str:
        return f"{self.workers} local worker process(es)"

    def _pool(self, channel) -> ProcessPoolExecutor:
        return ProcessPoolExecutor(self.workers, mp_context=_context(),
                                   initializer=_init_worker, initargs=(channel,))

    def run(self, fn: Callable, items: list, messages: bool = False
            ) -> Iterator[Outcome | Message]:
        queue, tries = deque(items), Counter()
        channel = _context().Queue() if messages else None
        try:
            while queue:
                pool = self._pool(channel)
                try:
                    yield from self._drain(pool, fn, queue, tries, channel)
                except BaseException:  # an interrupted client (or a closed generator)
                    _stop(pool)
                    raise
                pool.shutdown(wait=True)
        finally:
            if channel is not None:
                channel.close()
                channel.cancel_join_thread()

    @staticmethod
    def _messages(channel) -> Iterator[Message]:
        while channel is not None:
            try:
                payload = channel.get_nowait()
            except queues.Empty:
                return
            yield Message(payload)

    def _drain(self, pool, fn, queue: deque, tries: Counter, channel=None
               ) -> Iterator[Outcome | Message]:
        """Run items from `queue` on `pool` until both are empty or the pool breaks."""
        inflight: dict = {}
        broken = False
        poll = 0.05 if channel is not None else None
        while inflight or (queue and not broken):
            while queue and not broken and len(inflight) < self.workers:
                item = queue.popleft()
                try:
                    inflight[pool.submit(fn, item)] = item
                except BrokenProcessPool:
                    queue.appendleft(item)
                    broken = True
            if not inflight:
                break
            done, _ = wait(inflight, timeout=poll, return_when=FIRST_COMPLETED)
            yield from self._messages(channel)
            for fut in done:
                item = inflight.pop(fut)
                try:
                    value = fut.result()
                except BrokenProcessPool:
                    broken = True
                    tries[item] += 1
                    if tries[item] > self.retries:
                        yield Outcome(item, error=f"its worker process died {tries[item]} "
                                                  "times")
                    else:
                        queue.appendleft(item)
                except Exception as exc:  # the unit's own failure: report it, go on
                    yield Outcome(item, error=one_line(exc), exc=exc)
                else:
                    yield Outcome(item, value)

    def close(self) -> None:
        pass


def _stop(pool: ProcessPoolExecutor) -> None:
    """Stop a pool now: cancel what is queued, SIGTERM the workers, and wait for them, so
    that no worker outlives an interrupted client and no semaphore is left behind."""
    procs = list((getattr(pool, "_processes", None) or {}).values())
    for p in procs:
        try:
            p.terminate()
        except (OSError, ValueError, AttributeError):
            pass
    pool.shutdown(wait=True, cancel_futures=True)
    for p in procs:
        p.join(timeout=5)

