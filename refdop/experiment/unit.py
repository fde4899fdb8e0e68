"""The unit of work: one (task, algo, seed) run, start to end, in whichever process.

`run_unit(unit)` is what a local worker process or a Dask worker executes, for
`refdop.reproduce` and for the seeds `refdop.run` spreads over its cores. It writes no
file: it returns the run's results lines (refdop.storage.results.Record) and the bytes
of its checkpoint, and the client alone appends and saves them. While it runs, it
sends each iteration's line but the last to the client (refdop.experiment.executors.send,
a no-op where nobody listens), so that the client can write it, print the table and
move the progress bar as the run goes; the last comes with the checkpoint, which is
saved first. It is a plain module-level function of an installed package, so it
pickles by reference.

A local client checked the run's memory and time before it dispatched it, for every
worker at once (refdop.experiment.validate.check_cost); such a unit (`vouched`) does
not estimate them again (refdop.experiment.memory.vouch). On a Dask cluster the worker
checks them itself.
"""

from __future__ import annotations

import functools
import json
import os
import socket
import time
from dataclasses import dataclass, field


@dataclass(frozen=True)
class Unit:
    """One unit of work: one (task, algo, seed) run with its full config
    (refdop.algorithms.run_config: Config's keys and the algorithm's own parameters).
    `vouched`: its client checked its memory for every worker at once (local workers);
    False where the client cannot know the workers' memory (a Dask cluster)."""

    task: str
    algo: str
    seed: int
    config: dict = field(hash=False)
    vouched: bool = field(default=False, compare=False)

    @property
    def key(self) -> tuple[str, str, int]:
        return (self.task, self.algo, self.seed)

    @property
    def iterations(self) -> int:
        return int(self.config["iterations"])

    def __str__(self) -> str:
        return f"{self.task} {self.algo} seed {self.seed}"


@dataclass(frozen=True)
class UnitResult:
    """What one finished unit sends back to the client.

    lines: the run's results.jsonl lines (refdop.storage.results.record_line), iteration order.
    checkpoint: the .npz bytes of the trained network, or None when the algorithm has none.
    seconds, cpu_seconds: the unit's wall and CPU time in its worker (the CPU time is
    what the unit costs where other processes share the cores); worker: 'host:pid'.
    records: the lines as made (text, digest, metrics), so that the client never parses
    them again; empty for a result built by hand from `lines`.
    """

    unit: Unit
    lines: tuple[str, ...]
    checkpoint: bytes | None
    seconds: float
    worker: str
    cpu_seconds: float = float("nan")
    records: tuple = ()


@functools.lru_cache(maxsize=4)  # building a simulator (fetch's) takes seconds
def _sim(task: str, config_json: str):
    from refdop import config as cfg
    from refdop.experiment.harness import make_sim

    return make_sim(task, cfg.from_dict(json.loads(config_json)))


def run_unit(unit: Unit) -> UnitResult:
    """Run `unit` to its last iteration and return its lines and checkpoint (in a roomy
    stack: its first iteration may compile kernels, refdop.roomy_stack)."""
    from refdop import roomy_stack

    return roomy_stack.call(_run_unit, unit)


def _run_unit(unit: Unit) -> UnitResult:
    from refdop import algorithms
    from refdop import config as cfg
    from refdop.experiment import checkpoints, memory
    from refdop.experiment.executors import send
    from refdop.experiment.harness import Run
    from refdop.storage.results import make_record

    t0, c0 = time.perf_counter(), time.process_time()
    config, params = algorithms.from_run_config(unit.algo, unit.config)
    sim = _sim(unit.task, json.dumps(cfg.to_dict(config), sort_keys=True))
    if unit.vouched:
        memory.vouch(config, sim, unit.algo)
    run = Run(sim, config, unit.seed, unit.algo, params)
    records = []
    for rec in run.iterations():
        r = make_record(unit.task, unit.algo, unit.seed, rec.iteration, rec.metrics,
                        rec.timing, unit.config)
        records.append(r)
        if rec.iteration < config.iterations:
            send(r)
    net = run.algorithm.checkpoint()
    ck = None if net is None else checkpoints.net_bytes(
        net, unit.config, checkpoints.run_identity(unit.task, unit.algo, unit.seed, unit.config))
    return UnitResult(unit, tuple(r.text for r in records), ck, time.perf_counter() - t0,
                      f"{socket.gethostname()}:{os.getpid()}", time.process_time() - c0,
                      tuple(records))
