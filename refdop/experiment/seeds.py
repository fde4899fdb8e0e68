"""refdop.run's seeds on every core: one worker process per (algo, seed) run.

    run_parallel(sweep, pairs, stored, workers, bar)

The runs go to the local executor (executors.LocalExecutor, one BLAS thread per worker)
as units (unit.run_unit). A unit sends each iteration's line as it is made but the last,
which comes with the checkpoint; the client, which alone writes, appends them in the
sweep's order (`InOrder`): (algo, seed, iteration) in the order of `pairs`, a line
waiting until every line before it is written. So a kill leaves a prefix of that order,
and the same sweep with any number of workers writes the same file. What waits is only
lines (a few kB each), at most those of the runs that finish before the oldest one still
running.

On a fresh checkout every worker would compile the same kernels at once. So when the
runs need both halves of them (refdop.experiment.kernels: the network's and the
search's), the first two items are those halves, one per worker, and the runs that
follow load what the other worker compiled. With a warm cache the halves only load
kernels the runs load anyway. They write nothing and draw no run's random numbers.
"""

from __future__ import annotations

import contextlib
from dataclasses import dataclass

from refdop import algorithms, roomy_stack
from refdop.errors import INPUT_ERRORS, RefdopError
from refdop.experiment.executors import DEFAULT_RETRIES, LocalExecutor, Message
from refdop.experiment.kernels import compile_part
from refdop.experiment.unit import Unit, UnitResult, run_unit
from refdop.storage.results import Record


class InOrder:
    """The lines of `pairs` [(algo, seed)], written in order as they arrive."""

    def __init__(self, sweep, pairs: list[tuple[str, int]], stored: dict, bar):
        self.sweep, self.order, self.stored, self.bar = sweep, list(pairs), stored, bar
        self.iterations = sweep.config.iterations
        self.head = 0
        self.got: dict[tuple[str, int], dict[int, Record]] = {p: {} for p in self.order}
        self.next = {p: 1 for p in self.order}
        self.final: set[tuple[str, int]] = set()

    def line(self, r: Record) -> None:
        """A line a worker made (sent while it ran, or with its result); duplicates of a
        retried unit are dropped."""
        p = (r.algo, r.seed)
        if p not in self.got or r.iteration < self.next[p] or r.iteration in self.got[p]:
            return
        if r.iteration == self.iterations and p not in self.final:
            return  # the last line goes out after the checkpoint only
        self.got[p][r.iteration] = r
        self.bar.update(1)
        self.bar.set_postfix_str(f"{r.algo} seed {r.seed} iteration {r.iteration}",
                                 refresh=False)
        self._flush()

    def finished(self, result: UnitResult) -> None:
        """A unit's result: its checkpoint is saved, then its lines may go out."""
        u = result.unit
        p = (u.algo, u.seed)
        self.sweep.save_checkpoint(u.algo, u.seed, result.checkpoint)
        self.final.add(p)
        for r in result.records:
            self.line(r)
        self._flush()

    def _flush(self) -> None:
        while self.head < len(self.order):
            p = self.order[self.head]
            got = self.got[p]
            while self.next[p] in got:
                i = self.next[p]
                self.sweep.write(got.pop(i), self.stored[p].get(i))
                self.next[p] += 1
            if self.next[p] <= self.iterations:
                return
            self.head += 1

    def check_complete(self) -> None:
        if self.head < len(self.order):  # cannot happen: every unit ends or raises
            algo, seed = self.order[self.head]
            raise RefdopError(f"{algo} seed {seed}: its worker returned no result")


def _failure(outcome) -> BaseException:
    """What a failed unit raises in the client: its own error when it is bad input (one
    line, as in this process), otherwise one line naming the run."""
    if isinstance(outcome.exc, (*INPUT_ERRORS, MemoryError)):
        return outcome.exc
    return RefdopError(f"{outcome.item}: {outcome.error}")


@dataclass(frozen=True)
class Compile:
    """An item that compiles one half (refdop.experiment.kernels.PARTS) of task's kernels."""

    part: str
    task: str


def compile_items(task: str, algos, workers: int, n_units: int) -> list[Compile]:
    """The halves to compile first (module docstring): both, or none when fewer than two
    workers or runs would share them, or when the runs need only one of them."""
    if workers < 2 or n_units < 2:
        return []
    used = {part for a in algos for part in algorithms.get(a).memory}
    if not {"network", "tree"} <= used:
        return []
    return [Compile("network", task), Compile("search", task)]


def run_item(item):
    """A worker's item: a Compile (returns None) or a Unit (run_unit)."""
    if isinstance(item, Compile):
        roomy_stack.call(compile_part, item.part, item.task)
        return None
    return run_unit(item)


def run_parallel(sweep, pairs: list[tuple[str, int]], stored: dict, workers: int, bar) -> None:
    """Run `pairs` of `sweep` on `workers` worker processes (the module docstring)."""
    units = [Unit(sweep.task, a, s, sweep.run_configs[a], vouched=True) for a, s in pairs]
    first = compile_items(sweep.task, {a for a, _ in pairs}, workers, len(units))
    writer = InOrder(sweep, pairs, stored, bar)
    executor = LocalExecutor(workers, DEFAULT_RETRIES)
    # closing: whatever stops the loop (a fault, Ctrl-C) stops the workers at once
    with contextlib.closing(executor.run(run_item, [*first, *units], messages=True)) as events:
        for event in events:
            if isinstance(event, Message):
                writer.line(event.payload)
            elif isinstance(event.item, Compile):
                continue  # a failure there recurs, with its message, in the runs
            elif event.error is not None:
                raise _failure(event)
            else:
                writer.finished(event.value)
    writer.check_complete()
