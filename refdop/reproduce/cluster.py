"""Where units of work run on an existing Dask cluster (distributed.Client).

The executor takes what the local one takes (refdop.experiment.executors: a module-level
function and a list of items) and yields one `Outcome` per item as it finishes, in
completion order, to the client, which alone writes files. Every unit is submitted with
`retries=retries`, which re-runs a unit that raised; a unit whose worker died is
rescheduled by the scheduler itself, up to its `distributed.scheduler.allowed-failures`
times (default 3, set where the scheduler starts, see docs/reproduce.md). Should the
client lose the scheduler for a moment (Dask then cancels every future), the unfinished
units are submitted again once it has reconnected, each at most `retries` times.
"""

from __future__ import annotations

import time
import uuid
from collections import Counter
from collections.abc import Callable, Iterator

from refdop.errors import RefdopError
from refdop.experiment.executors import DEFAULT_RETRIES, Outcome, one_line

CLUSTER_EXTRA = 'pip install -e ".[cluster]"'

#: the schemes a Dask scheduler listens on, and which a client here can reach
SCHEMES = ("tcp", "tls", "ws", "wss", "ucx")


def check_address(address) -> tuple[str, str, int]:
    """(scheme, host, port) of a scheduler address such as tcp://host:8786, or one line."""
    example = "e.g. tcp://127.0.0.1:8786"
    if not isinstance(address, str) or not address.strip():
        raise RefdopError(f"--scheduler must be the address of a Dask scheduler ({example}), "
                          f"got {address!r}")
    scheme, sep, rest = address.partition("://")
    if not sep:
        scheme, rest = "tcp", address
    if scheme == "inproc":
        raise RefdopError(f"--scheduler {address!r}: an inproc address names a scheduler "
                          f"inside one process; give a running scheduler's address ({example})")
    if scheme not in SCHEMES:
        raise RefdopError(f"--scheduler {address!r}: unknown scheme {scheme!r}; use one of "
                          f"{', '.join(SCHEMES)} ({example})")
    host, colon, port = rest.rpartition(":")
    host = host.strip("[]")
    if not colon or not host or "/" in host or not port.isdigit() or \
            not 1 <= int(port) <= 65535:
        raise RefdopError(f"--scheduler {address!r}: needs a host and a port in [1, 65535] "
                          f"({example})")
    return scheme, host, int(port)


def _reachable(address: str, host: str, port: int, timeout: float) -> None:
    """One line at once when nothing listens at host:port (rather than Dask's timeout)."""
    import socket

    try:
        with socket.create_connection((host, port), timeout=timeout):
            pass
    except OSError as exc:
        raise RefdopError(f"cannot reach the Dask scheduler at {address!r} "
                          f"({exc.strerror or one_line(exc)}); start it, or check the "
                          "address") from None


class DaskExecutor:
    """Units on the Dask cluster whose scheduler listens at `address`."""

    def __init__(self, address: str, retries: int = DEFAULT_RETRIES, timeout: float = 15.0):
        scheme, host, port = check_address(address)
        try:
            import distributed
        except ImportError:
            raise RefdopError("--scheduler needs Dask.distributed, an optional extra: "
                              f"{CLUSTER_EXTRA}") from None
        if scheme != "ucx":
            _reachable(address, host, port, min(timeout, 5.0))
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
