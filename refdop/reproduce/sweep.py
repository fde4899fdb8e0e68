"""The client of a reproduction: resume, dispatch the units, save what comes back, report.

    Reproduction(grid, out, executor).run()

1. Take the directory's lock; refuse, before anything is written, a link or a device
   where a file goes, a bad log, and a config that cannot fit or end (its memory for
   as many runs as there are local workers, and its time: refdop.experiment.validate);
   write or check the manifest, remove temporary files that a killed write left.
2. Read results.jsonl: runs that are done are skipped; the rest go to the executor.
3. Save every finished unit as it arrives (store.Store.save), tick the progress bar.
4. Write the figures and REPRODUCTION.md from the lines read in 2 and saved in 3.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import os
import sys
import time

from tqdm import tqdm

from refdop import algorithms
from refdop.errors import RefdopError
from refdop.experiment.unit import Unit, run_unit
from refdop.reproduce import judge, writer
from refdop.reproduce.figures import task_figures
from refdop.reproduce.grid import Grid
from refdop.reproduce.stats import Series, series
from refdop.reproduce.store import Store, task_sim


class Reproduction:
    def __init__(self, grid: Grid, out: str, executor, report: str | None = None,
                 quiet: bool = False, command: str = "python -m refdop.reproduce"):
        self.grid, self.executor, self.quiet, self.command = grid, executor, quiet, command
        self.store = Store(out)
        self.report = report or os.path.join(out, "REPRODUCTION.md")
        self.failures: list[str] = []
        self.hosts: set[str] = set()

    def _say(self, text: str) -> None:
        if not self.quiet:
            tqdm.write(text, file=sys.stdout)

    def run(self) -> int:
        """Run what is not done yet, then report. 0 when every run finished, 1 if not."""
        from refdop.storage.files import check_target

        check_target(self.report)  # a link, a device or a directory is refused now
        self.store.prepare()
        if not os.path.isdir(os.path.dirname(os.path.abspath(self.report))):
            raise RefdopError(f"--report {self.report!r}: its directory does not exist; "
                              "choose another path")
        with self.store.lock():
            self.store.check_files(self.grid.units())
            self.store.check_logs()
            self._check_cost()
            self.store.claim(self.grid)
            gone = self.store.clean_temps()
            if gone:
                self._say(f"removed {len(gone)} temporary file(s) that an interrupted write "
                          f"left ({gone[0]}{', ...' if len(gone) > 1 else ''})")
            t0 = time.perf_counter()
            ran, resumed = 0, 0
            try:
                ran, resumed = self._dispatch()
            finally:
                self.wall = dict(seconds=time.perf_counter() - t0, ran=ran, resumed=resumed,
                                 executor=self.executor.describe(), machine=writer.machine(),
                                 hosts=sorted(self.hosts))
                self.store.log_invocation({**self.wall, "failed": len(self.failures),
                                           "finished": time.strftime("%Y-%m-%d %H:%M:%S")})
            self._write_report()
        for f in self.failures:
            print(f"refdop: error: {f}", file=sys.stderr)
        return 1 if self.failures else 0

    @property
    def _local(self) -> bool:
        return hasattr(self.executor, "workers")

    def _check_cost(self) -> None:
        """Every (task, algo)'s memory, for as many runs at once as there are local workers
        (each in its own process), and its time: one line now rather than a failure per
        unit after dispatch. On a Dask cluster the workers check their own memory."""
        from refdop.experiment import validate

        runs = min(getattr(self.executor, "workers", 1), max(1, len(self.grid.units())))
        for t in self.grid.tasks:
            for a in self.grid.algos[t]:
                config, _ = algorithms.from_run_config(a, self.grid.run_config(t, a))
                sim = task_sim(t, json.dumps(self.grid.configs[t], sort_keys=True))
                what = f"{algorithms.label(a)} on {t}"
                if self._local:
                    validate.check_cost(config, sim, a, runs, processes=runs, what=what)
                else:
                    validate.check_time(config, sim, a, what)

    def _checkpoints(self, algo: str) -> bool:
        return bool(algorithms.get(algo).learns)

    def _todo(self, units: list[Unit], stored: dict) -> list[Unit]:
        """The units not done yet; a checkpoint that is not its run's is said, one line."""
        todo = []
        for u in units:
            rows = stored.get(u.key, {})
            if set(rows) == set(range(1, u.iterations + 1)) and self._checkpoints(u.algo):
                problem = self.store.checkpoint_problem(u)
                if problem:
                    self._note(f"{self.store.checkpoint_path(u)}: {problem}; recomputing it "
                               f"from seed {u.seed}")
                    todo.append(u)
            elif not self.store.finished(u, rows, self._checkpoints(u.algo)):
                todo.append(u)
        return [dataclasses.replace(u, vouched=self._local) for u in todo]

    @staticmethod
    def _note(text: str) -> None:
        tqdm.write(f"refdop: {text}", file=sys.stderr)

    def _dispatch(self) -> tuple[int, int]:
        stored = self.stored = self.store.load()
        if self.store.dropped:
            self._say(f"{self.store.results.path}: dropped a torn last line (a write that a "
                      "kill interrupted); its run is done again")
        units = self.grid.units()
        todo = self._todo(units, stored)
        done = len(units) - len(todo)
        if done:
            self._say(f"{done} of {len(units)} runs already in {self.store.results.path}; "
                      "resuming")
        self._say(f"{len(todo)} run(s) on {self.executor.describe()}")
        # closing: whatever stops the loop (a fault, Ctrl-C) stops the workers at once
        with tqdm(total=len(units), initial=done, unit="run", desc="runs", file=sys.stderr,
                  disable=self.quiet, dynamic_ncols=True, smoothing=0.1) as bar, \
                contextlib.closing(self.executor.run(run_unit, todo)) as outcomes:
            for outcome in outcomes:
                unit: Unit = outcome.item
                if outcome.error is not None:
                    self.failures.append(f"{unit} failed: {outcome.error}")
                    self._say(f"{unit}: FAILED ({outcome.error})")
                else:
                    self.store.save(outcome.value, stored.setdefault(unit.key, {}))
                    self.store.log_unit(outcome.value)
                    self.hosts.add(outcome.value.worker.rsplit(":", 1)[0])
                    self._say(self._line(outcome.value))
                bar.update(1)
        return len(todo) - len(self.failures), done

    @staticmethod
    def _line(result) -> str:
        m = result.records[-1].metrics if result.records else json.loads(
            result.lines[-1])["metrics"]
        reward = m.get("reward")
        return (f"{result.unit}: reward {reward:.2f}, {m.get('states_explored')} states "
                f"explored, {result.seconds:.1f} s on {result.worker}")

    # --- the report -----------------------------------------------------------------------
    def _series(self, stored: dict) -> dict[str, dict[str, Series]]:
        out = {}
        for t in self.grid.tasks:
            n_it = self.grid.configs[t]["iterations"]
            found = {a: series(stored, t, a, self.grid.seeds, n_it) for a in self.grid.algos[t]}
            out[t] = {a: s for a, s in found.items() if s is not None}
        return out

    def _notes(self, stored: dict, runs: dict) -> list[str]:
        notes = []
        for t in self.grid.tasks:
            for a in self.grid.algos[t]:
                s = runs[t].get(a)
                if s is None or s.n < len(self.grid.seeds):
                    have = 0 if s is None else s.n
                    notes.append(f"{t} {algorithms.label(a)}: {have} of {len(self.grid.seeds)} "
                                 "runs finished; the numbers use those that did.")
        if any("planner_reward" not in row.metrics for rows in stored.values()
               for row in rows.values()):
            notes.append("Some results lines have no `planner_reward`: there the planner "
                         "reward shown is the headline `reward`.")
        return notes + self.failures

    def _write_report(self) -> None:
        stored = self.stored  # what _dispatch read and saved: no line is read again
        runs = self._series(stored)
        figures = {t: task_figures(t, list(r.values()), self.store.figures)
                   for t, r in runs.items() if r}
        verdicts = judge.judge_all(runs)
        earlier = [e for e in self.store.invocations()[:-1] if e.get("ran")]
        writer.write(self.report, self.grid, runs, figures, verdicts,
                     {**self.wall, "earlier": earlier, "units": self.store.unit_times()},
                     self.command, self._notes(stored, runs))
        self._say(f"Report: {self.report}")
