"""Where units of work run: local worker processes, or an existing Dask cluster.

Both executors take a module-level function and a list of items, and yield one
`Outcome` per item as it finishes, in completion order, to the client, which alone
writes files. A worker process that dies loses only the units it was running:

- local (concurrent.futures.ProcessPoolExecutor): a dead worker breaks the pool, so
  the pool is rebuilt and the units that were in flight are submitted again, each at
  most `retries` times. Only `workers` units are in flight at once, so a unit that
  is merely queued is never charged for another unit's crash. An exception raised by
  a unit is its outcome (runs are deterministic: trying again would raise again).
- Dask (distributed.Client): every unit is submitted with `retries=retries`, which
  re-runs a unit that raised; a unit whose worker died is rescheduled by the scheduler
  itself, up to its `distributed.scheduler.allowed-failures` times (default 3, set
  where the scheduler starts, see docs/reproduce.md). Should the client lose the
  scheduler for a moment (Dask then cancels every future), the unfinished units are
  submitted again once it has reconnected, each at most `retries` times.
"""

from __future__ import annotations

import multiprocessing
import os
import time
import uuid
from collections import Counter, deque
from collections.abc import Callable, Iterator
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from typing import Any

from refdop.errors import RefdopError

DEFAULT_RETRIES = 3
CLUSTER_EXTRA = 'pip install -e ".[cluster]"'
THREAD_VARS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


@dataclass(frozen=True)
class Outcome:
    """One finished item: its `value`, or `error` (one line) when it failed for good."""

    item: Any
    value: Any = None
    error: str | None = None


def one_line(exc: BaseException) -> str:
    return " ".join(f"{type(exc).__name__}: {exc}".split())


#: what the fork server imports once, so that each worker process starts warm
PRELOAD = ["numpy", "numba", "refdop.reproduce.unit", "refdop.experiment.harness",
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
    if "forkserver" not in multiprocessing.get_all_start_methods():
        return multiprocessing.get_context("spawn")
    ctx = multiprocessing.get_context("forkserver")
    ctx.set_forkserver_preload(PRELOAD)
    return ctx


class LocalExecutor:
    """Units on `workers` local processes, forked from a preloaded fork server."""

    def __init__(self, workers: int | None = None, retries: int = DEFAULT_RETRIES):
        if workers is None:
            workers = os.cpu_count() or 1
        if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
            raise RefdopError(f"--workers must be an integer >= 1, got {workers!r}")
        self.workers, self.retries = workers, retries

    def describe(self) -> str:
        return f"{self.workers} local worker process(es)"

    def _pool(self) -> ProcessPoolExecutor:
        return ProcessPoolExecutor(self.workers, mp_context=_context())

    def run(self, fn: Callable, items: list) -> Iterator[Outcome]:
        queue, tries = deque(items), Counter()
        while queue:
            pool = self._pool()
            try:
                yield from self._drain(pool, fn, queue, tries)
            except BaseException:  # an interrupted client (or a closed generator): go now
                pool.shutdown(wait=False, cancel_futures=True)
                raise
            pool.shutdown(wait=True)

    def _drain(self, pool, fn, queue: deque, tries: Counter) -> Iterator[Outcome]:
        """Run items from `queue` on `pool` until both are empty or the pool breaks."""
        inflight: dict = {}
        broken = False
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
            done, _ = wait(inflight, return_when=FIRST_COMPLETED)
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
                    yield Outcome(item, error=one_line(exc))
                else:
                    yield Outcome(item, value)

    def close(self) -> None:
        pass


class DaskExecutor:
    """Units on the Dask cluster whose scheduler listens at `address`."""

    def __init__(self, address: str, retries: int = DEFAULT_RETRIES, timeout: float = 15.0):
        try:
            import distributed
        except ImportError:
            raise RefdopError("--scheduler needs Dask.distributed, an optional extra: "
                              f"{CLUSTER_EXTRA}") from None
        self._as_completed = distributed.as_completed
        try:
            self.client = distributed.Client(address, timeout=timeout, set_as_default=False)
        except (OSError, TimeoutError, ValueError) as exc:
            raise RefdopError(f"cannot reach the Dask scheduler at {address!r} "
                              f"({one_line(exc)})") from None
        self.address, self.retries = address, retries

    def describe(self) -> str:
        workers = self.client.scheduler_info().get("workers", {})
        threads = sum(w.get("nthreads", 0) for w in workers.values())
        return (f"Dask scheduler {self.address} ({len(workers)} worker(s), {threads} "
                f"thread(s))")

    def _submit(self, fn: Callable, item, priority: int):
        key = f"refdop-{'-'.join(str(item).split())}-{uuid.uuid4().hex[:8]}"
        return self.client.submit(fn, item, key=key, pure=False, retries=self.retries,
                                  priority=priority)

    def _connected(self, timeout: float = 60.0) -> bool:
        """Wait until the client is connected to the scheduler again (it reconnects by
        itself after losing the connection); False when it does not within `timeout`."""
        deadline = time.monotonic() + timeout
        while self.client.status != "running":
            if self.client.status in ("closing", "closed") or time.monotonic() > deadline:
                return False
            time.sleep(0.1)
        return True

    def run(self, fn: Callable, items: list) -> Iterator[Outcome]:
        from concurrent.futures import CancelledError

        futures = {self._submit(fn, item, len(items) - k): item  # in the order given
                   for k, item in enumerate(items)}
        tries: Counter = Counter()
        pending = self._as_completed(list(futures), loop=self.client.loop)
        try:
            for fut in pending:
                item = futures.pop(fut)
                try:
                    value = fut.result()
                except CancelledError as exc:
                    # The client lost the scheduler for a moment, which cancels every
                    # future: submit the unit again once the client is back.
                    tries[item] += 1
                    if tries[item] <= self.retries and self._connected():
                        new = self._submit(fn, item, 0)
                        futures[new] = item
                        pending.add(new)
                    else:
                        yield Outcome(item, error=one_line(exc))
                except Exception as exc:  # raised retries+1 times, or killed its workers
                    yield Outcome(item, error=one_line(exc))
                else:
                    yield Outcome(item, value)
                fut.release()
        finally:
            for fut in futures:  # an interrupted client: free the cluster of its units
                fut.cancel()

    def close(self) -> None:
        self.client.close()
