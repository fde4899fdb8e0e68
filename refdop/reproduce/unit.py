"""The unit of work: one (task, algo, seed) run, start to end, in whichever process.

`run_unit(unit)` is what a local worker process or a Dask worker executes. It writes
no file the client can see: it returns the run's results lines and the bytes of its
checkpoint, and the client alone appends and saves them (store.py). It is a plain
module-level function of an installed package, so it pickles by reference.
"""

from __future__ import annotations

import json
import os
import socket
import tempfile
import time
from dataclasses import dataclass

from refdop.reproduce.grid import Unit


@dataclass(frozen=True)
class UnitResult:
    """What one finished unit sends back to the client.

    lines: the run's results.jsonl lines (refdop.storage.results.record_line), iteration order.
    checkpoint: the .npz bytes of the trained network, or None when the algorithm has none.
    seconds, cpu_seconds: the unit's wall and CPU time in its worker (the CPU time is
    what the unit costs where other processes share the cores); worker: 'host:pid'.
    """

    unit: Unit
    lines: tuple[str, ...]
    checkpoint: bytes | None
    seconds: float
    worker: str
    cpu_seconds: float = float("nan")


def _normalised(x):
    """x as it reads back from JSON (tuples become lists, NumPy floats plain floats)."""
    return json.loads(json.dumps(x, sort_keys=True, allow_nan=False))


def _checkpoint_bytes(run, unit: Unit) -> bytes | None:
    """The run's network as .npz bytes, through a private temporary file."""
    net = run.algorithm.checkpoint()
    if net is None:
        return None
    from refdop.nn.checkpoint import save_checkpoint

    with tempfile.TemporaryDirectory(prefix="refdop-unit-") as tmp:
        path = os.path.join(tmp, "qnet.npz")
        save_checkpoint(path, net, config=unit.config,
                        extra=dict(task=unit.task, algo=unit.algo, seed=unit.seed))
        with open(path, "rb") as fh:
            return fh.read()


def run_unit(unit: Unit) -> UnitResult:
    """Run `unit` to its last iteration and return its lines and checkpoint."""
    from refdop import algorithms
    from refdop.experiment.harness import Run, make_sim
    from refdop.storage.results import record_line

    t0, c0 = time.perf_counter(), time.process_time()
    config, params = algorithms.from_run_config(unit.algo, unit.config)
    run = Run(make_sim(unit.task, config), config, unit.seed, unit.algo, params)
    lines = [record_line(unit.task, unit.algo, unit.seed, rec.iteration,
                         _normalised(rec.metrics), rec.timing, unit.config)
             for rec in run.iterations()]
    ck = _checkpoint_bytes(run, unit)
    return UnitResult(unit, tuple(lines), ck, time.perf_counter() - t0,
                      f"{socket.gethostname()}:{os.getpid()}", time.process_time() - c0)
