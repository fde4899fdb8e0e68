"""A sweep: every (algo, seed) of one task, resumable, with progress, table and figure.

Seeds of one algorithm run in lockstep (iteration 1 of every seed, then iteration
2, ...), so that the table can print the mean and std over seeds after each
iteration. Every record is appended to results.jsonl as soon as it exists.

The output directory holds this sweep only (refdop.storage.outdir): its manifest is written
first, and another task or config is refused. Before any run starts, the memory the
runs need is estimated (refdop.experiment.memory): a config that does not fit even one run at
a time is refused in one line, and seeds run in lockstep groups of at most
LOCKSTEP_BYTES of estimated memory, and of what is available (all of them, for the
paper's sizes; with more than one group, the table is printed at the end). A run is
built when it starts and released as soon as its last iteration is written, so the
sweep's memory does not grow with the number of finished seeds.

Resuming skips a finished run only when its checkpoint (DOP) is sound: present,
matching the sha256 recorded next to it, and loading. An unsound one is recomputed
from the seed; the recomputed lines must match the stored ones, digest for digest.
"""

from __future__ import annotations

import json
import os
import sys
import time

from tqdm import tqdm

from refdop import algorithms
from refdop import config as cfg
from refdop.errors import RefdopError
from refdop.experiment import memory, report
from refdop.experiment.harness import Run, make_sim, save_checkpoint
from refdop.storage.outdir import MANIFEST, OutDir, identity, io_error
from refdop.storage.results import ResultsFile, record_line

#: estimated memory that seeds stepped in lockstep may take together (512 MiB: the paper's
#: 10 nav seeds of DOP fit, so their table is printed as they go)
LOCKSTEP_BYTES = 2**29
FIGURE = "figure.png"
RESULTS = "results.jsonl"


def _slim(metrics: dict) -> dict:
    """The metrics a sweep keeps in memory for the table and figure: the scalars (the
    per-episode lists go to results.jsonl only, as they grow with eval_episodes)."""
    return {k: v for k, v in metrics.items() if not isinstance(v, (list, dict))}


def _nothing(metrics: dict) -> dict:
    return {}


class _Ticker:
    """The progress bar's heartbeat inside an iteration: at most every `every` seconds,
    show which run is working and how many units of work (search calls, Adam steps)
    it has done, so that a long iteration never looks hung."""

    def __init__(self, bar, every: float = 0.5):
        self.bar, self.every, self.label, self.n, self.last = bar, every, "", 0, 0.0

    def start(self, label: str) -> None:
        self.label, self.n = label, 0

    def __call__(self) -> None:
        self.n += 1
        now = time.monotonic()
        if now - self.last >= self.every:
            self.last = now
            self.bar.set_postfix_str(f"{self.label}: {self.n} steps", refresh=True)


class Sweep:
    def __init__(self, task: str, algos: list[str], config: cfg.Config, seeds: list[int],
                 out: str, quiet: bool = False, params: dict | None = None):
        self.task, self.algos, self.config, self.seeds, self.out = task, algos, config, seeds, out
        self.quiet = quiet
        self.dir = OutDir(out)
        self.results = ResultsFile(self.dir.file(RESULTS))
        self.conf_dict = cfg.to_dict(config)
        #: each algorithm's own parameters, and its runs' stored config (Config + those)
        self.params = {a: (params or {}).get(a) or algorithms.get(a).make_params() for a in algos}
        self.run_configs = {a: algorithms.run_config(config, self.params[a]) for a in algos}
        self.metrics: dict[str, dict[int, list[dict]]] = {a: {} for a in algos}
        self.ident: dict | None = None

    # --- output ---------------------------------------------------------------------------
    def _say(self, text: str) -> None:
        if not self.quiet:
            tqdm.write(text, file=sys.stdout)

    @staticmethod
    def _note(text: str) -> None:
        """A repair the sweep made (quiet or not): on stderr, one line."""
        tqdm.write(f"refdop: {text}", file=sys.stderr)

    # --- the directory --------------------------------------------------------------------
    def _claim(self, sim) -> None:
        """Check the files, then make the directory this sweep's (manifest first)."""
        self.dir.check_files([RESULTS, FIGURE, MANIFEST, ".lock"] +
                             [os.path.basename(self._checkpoint_path(s)) for s in self.seeds])
        self.ident = identity(self.task, self.conf_dict, sim)
        self.dir.claim(self.ident, adopt=lambda: self.results.load(self.ident, keep=_nothing))
        gone = self.dir.clean_temps()
        if gone:
            self._note(f"{self.out}: removed {len(gone)} temporary file(s) that an "
                       f"interrupted write left ({gone[0]}{', ...' if len(gone) > 1 else ''})")

    def _checkpoint_path(self, seed: int) -> str:
        return self.dir.file(f"qnet-seed{seed}.npz")

    def _save_checkpoint(self, run: Run) -> None:
        from refdop.nn.checkpoint import file_digest, record_digest

        path = self._checkpoint_path(run.seed)
        if save_checkpoint(path, run):
            try:
                digest = file_digest(path)
            except OSError as exc:
                raise io_error(path, exc, "read") from None
            record_digest(path, digest)

    # --- memory ---------------------------------------------------------------------------
    def _group_size(self, sim, algo: str, n_todo: int) -> int:
        """Seeds stepped in lockstep: as many as fit in LOCKSTEP_BYTES and in the available
        memory, at least one; a config that does not fit even once is refused."""
        one = memory.check(memory.estimate(self.config, sim, algo),
                           what=f"{algorithms.label(algo)} on {self.task}")
        size = LOCKSTEP_BYTES // max(one.per_run, 1)
        available = memory.available_bytes()
        if available is not None:
            size = min(size, available // max(one.per_run, 1))
        return int(max(1, min(n_todo, size)))

    # --- the runs -------------------------------------------------------------------------
    def _stored(self, algo: str):
        """This algo's stored lines per seed, each checked against this sweep."""
        stored = self.results.load(self.ident, keep=_slim, configs=self.run_configs)
        if self.results.dropped:
            self._note(f"{self.results.path}: dropped a torn last line (a write that was "
                       "interrupted); it is recomputed")
        return {s: stored.get((self.task, algo, s), {}) for s in self.seeds}

    def _finished(self, algo: str, seed: int, rows: dict, sim) -> bool:
        """All iterations stored and, for an algorithm that saves one, a sound checkpoint."""
        if len(rows) != self.config.iterations:
            return False
        if not algorithms.get(algo).learns:
            return True
        from refdop.nn.checkpoint import verify_checkpoint

        path = self._checkpoint_path(seed)
        problem = verify_checkpoint(path, sim.obs_shape, sim.n_actions)
        if problem:
            self._note(f"{path}: {problem}; recomputing it from seed {seed}")
        return problem is None

    def _run_algo(self, algo: str, sim, bar, ticker: _Ticker) -> None:
        stored = self._stored(algo)
        I = self.config.iterations
        done = [s for s in self.seeds if self._finished(algo, s, stored[s], sim)]
        todo = [s for s in self.seeds if s not in done]
        for s in done:
            self.metrics[algo][s] = [stored[s][i].metrics for i in range(1, I + 1)]
            bar.update(I)
        if done:
            self._say(f"{algorithms.label(algo)}: seeds {done} already finished in "
                      f"{self.out}; skipped")
        group = self._group_size(sim, algo, len(todo)) if todo else 1
        live = group >= len(todo)  # one group: the table is printed as it goes
        for start in range(0, len(todo), group):
            self._run_group(algo, sim, todo[start:start + group], stored, bar, ticker,
                            done if live else None)
        if not live:
            for i in range(1, I + 1):
                self._say(self._table_row(algo, i, stored, done))

    def _table_row(self, algo: str, i: int, stored, done) -> str:
        recs = [self.metrics[algo][s][i - 1] for s in self.seeds]
        secs = sum(stored[s][i].seconds for s in done) + self._secs.get((algo, i), 0.0)
        return report.row(algo, i, recs, secs)

    def _run_group(self, algo: str, sim, seeds: list[int], stored, bar, ticker, done) -> None:
        """Run `seeds` in lockstep; each run is released after its last iteration."""
        I = self.config.iterations
        runs, gens = {}, {}
        for i in range(1, I + 1):
            for s in seeds:
                if i == 1:  # built when first needed: with I = 1, one run at a time
                    runs[s] = Run(sim, self.config, s, algo, self.params[algo])
                    gens[s] = runs[s].iterations(tick=ticker)
                    self.metrics[algo][s] = []
                ticker.start(f"{algo} seed {s} iteration {i}")
                rec = next(gens[s])
                line = record_line(self.task, algo, s, i, rec.metrics, rec.timing,
                                   self.run_configs[algo])
                self._secs[(algo, i)] = self._secs.get((algo, i), 0.0) + rec.timing["total"]
                if i == I:  # before the last line, so a finished line implies its checkpoint
                    self._save_checkpoint(runs[s])
                self._keep_or_append(algo, s, i, line, stored[s].get(i))
                self.metrics[algo][s].append(_slim(json.loads(line)["metrics"]))
                bar.update(1)
                if i == I:  # the run is over: let its tree, network and dataset go
                    gens.pop(s).close()
                    del runs[s]
            if done is not None:
                self._say(self._table_row(algo, i, stored, done))

    def _keep_or_append(self, algo: str, s: int, i: int, line: str, old) -> None:
        """Append a new line; a stored one must have the recomputed line's digest."""
        if old is None:
            self.results.append(line)
            return
        if json.loads(line)["digest"] != old.digest:
            raise RefdopError(f"{self.results.path}:{old.lineno}: resumed {algo} seed {s} "
                              f"iteration {i} differs from the stored result (was the code "
                              "or an installed package changed?); choose another --out")

    def run(self) -> None:
        with self.dir.lock():
            self._run()

    def _run(self) -> None:
        sim = make_sim(self.task, self.config)
        self._claim(sim)
        self._secs: dict[tuple[str, int], float] = {}  # wall time per (algo, iteration)
        total = len(self.algos) * len(self.seeds) * self.config.iterations
        if len(self.seeds) < 10:
            self._say(f"{self.task}: {', '.join(self.algos)} x {len(self.seeds)} seeds "
                      f"({self.seeds[0]}..{self.seeds[-1]}), {self.config.iterations} "
                      f"iterations. The paper averages 10 seeds; use --seeds 10 for that.")
        self._say(report.header())
        # disable=None: no bar when stderr is not a terminal, so that an error or an
        # interruption is the first line there
        with tqdm(total=total, desc=self.task, unit="it", disable=True if self.quiet else None,
                  file=sys.stderr, leave=False) as bar:
            ticker = _Ticker(bar)
            for algo in self.algos:
                self._run_algo(algo, sim, bar, ticker)
                self.figure()
        self._say(self.summary())

    def figure(self) -> str:
        from refdop.experiment.figure import make_figure

        path = self.dir.file(FIGURE)
        by_algo = {a: [self.metrics[a][s] for s in self.seeds if self.metrics[a].get(s)]
                   for a in self.algos if self.metrics[a]}
        if by_algo:
            try:
                make_figure(self.task, by_algo, path)
            except OSError as exc:
                raise io_error(path, exc) from None
        return path

    def summary(self) -> str:
        return report.summary(self.task, self.algos, self.seeds, self.metrics, self.config,
                              self.results.path, self.dir.file(FIGURE))
