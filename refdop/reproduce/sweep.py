"""The client of a reproduction: resume, dispatch the units, save what comes back, report.

    Reproduction(grid, out, executor).run()

1. Take the directory's lock, write or check the manifest, remove temporary files
   that a killed write left behind.
2. Read results.jsonl: runs that are done are skipped; the rest go to the executor.
3. Save every finished unit as it arrives (store.Store.save), tick the progress bar.
4. Re-read results.jsonl and write the figures and REPRODUCTION.md from it.
"""

from __future__ import annotations

import json
import os
import re
import sys
import time

from tqdm import tqdm

from refdop import algorithms
from refdop.reproduce import claims, writer
from refdop.reproduce.figures import task_figures
from refdop.reproduce.grid import Grid, Unit
from refdop.reproduce.stats import Series, series
from refdop.reproduce.store import Store
from refdop.reproduce.unit import run_unit

TEMP = re.compile(r"^.+\.tmp\d+$")  # what refdop.storage.outdir.write_atomic leaves when killed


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
        self.store.prepare()
        with self.store.lock():
            self.store.claim(self.grid)
            self._clean_temps()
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

    def _clean_temps(self) -> None:
        for folder in (self.store.out, self.store.checkpoints):
            for name in os.listdir(folder):
                if TEMP.match(name) and os.path.isfile(os.path.join(folder, name)):
                    os.remove(os.path.join(folder, name))

    def _checkpoints(self, algo: str) -> bool:
        return bool(algorithms.get(algo).learns)

    def _dispatch(self) -> tuple[int, int]:
        stored = self.store.load()
        if self.store.dropped:
            self._say(f"{self.store.results.path}: dropped a torn last line (a write that a "
                      "kill interrupted); its run is done again")
        units = self.grid.units()
        todo = [u for u in units
                if not self.store.finished(u, stored.get(u.key, {}), self._checkpoints(u.algo))]
        done = len(units) - len(todo)
        if done:
            self._say(f"{done} of {len(units)} runs already in {self.store.results.path}; "
                      "resuming")
        self._say(f"{len(todo)} run(s) on {self.executor.describe()}")
        with tqdm(total=len(units), initial=done, unit="run", desc="runs", file=sys.stderr,
                  disable=self.quiet, dynamic_ncols=True, smoothing=0.1) as bar:
            for outcome in self.executor.run(run_unit, todo):
                unit: Unit = outcome.item
                if outcome.error is not None:
                    self.failures.append(f"{unit} failed: {outcome.error}")
                    self._say(f"{unit}: FAILED ({outcome.error})")
                else:
                    self.store.save(outcome.value, stored.get(unit.key, {}))
                    self.store.log_unit(outcome.value)
                    self.hosts.add(outcome.value.worker.rsplit(":", 1)[0])
                    self._say(self._line(outcome.value))
                bar.update(1)
        return len(todo) - len(self.failures), done

    @staticmethod
    def _line(result) -> str:
        m = json.loads(result.lines[-1])["metrics"]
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
        stored = self.store.load()
        runs = self._series(stored)
        figures = {t: task_figures(t, list(r.values()), self.store.figures)
                   for t, r in runs.items() if r}
        verdicts = claims.judge_all(runs)
        earlier = [e for e in self.store.invocations()[:-1] if e.get("ran")]
        writer.write(self.report, self.grid, runs, figures, verdicts,
                     {**self.wall, "earlier": earlier, "units": self.store.unit_times()},
                     self.command, self._notes(stored, runs))
        self._say(f"Report: {self.report}")
