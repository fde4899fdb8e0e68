"""A sweep: every (algo, seed) of one task, resumable, with progress, table and figure.

The output directory holds this sweep only (refdop.storage.outdir): its manifest is
written first, and another task or config is refused. Before any run starts, each
algorithm's memory is estimated once (refdop.experiment.memory) and its time bounded
(refdop.experiment.validate.check_cost): a config that cannot fit, or cannot end, is
refused in one line, and the runs do not estimate again.

Seeds run on every core by default (`workers=None`), one seed per worker process of
the local executor (refdop.experiment.executors), each worker with one BLAS thread; as
many at once as the memory holds, and in this process when the whole sweep is too small
to pay for starting workers (its time estimate below PARALLEL_MIN_SECONDS). `workers=1`
runs in this process: the seeds of one algorithm in lockstep (iteration 1 of every seed,
then iteration 2, ...), in groups of at most LOCKSTEP_BYTES of estimated memory. Each run
is released as soon as its last iteration is written.

Lines are appended as they are made, in an order fixed by the sweep alone: in this
process by (algo, iteration, seed) within each lockstep group, across workers by
(algo, seed, iteration) (a line waits until every line before it is written, so that a
kill leaves a prefix of that order). A line's content and digest do not depend on the
order or on the number of workers: the two ways give the same lines, in their two
orders, and a resume reads them by key. The table prints each row once every seed has
that iteration; the progress bar moves with every iteration a worker finishes.

Resuming skips a finished run only when its checkpoint (algorithms that learn) is
sound: present, matching the sha256 recorded next to it, loading, and carrying this
run's identity (refdop.experiment.checkpoints). Any other is recomputed from the seed;
the recomputed lines must match the stored ones, digest for digest.
"""

from __future__ import annotations

import contextlib
import dataclasses
import importlib
import io
import os
import sys
import threading
import time

from tqdm import tqdm

from refdop import algorithms
from refdop import config as cfg
from refdop.errors import RefdopError
from refdop.experiment import checkpoints, memory, report, validate
from refdop.experiment.harness import Run, make_sim
from refdop.storage.outdir import MANIFEST, OutDir, identity, write_atomic
from refdop.storage.results import Record, ResultsFile, make_record

#: estimated memory that seeds stepped in lockstep may take together (512 MiB: the paper's
#: 10 nav seeds of DOP fit, so their table is printed as they go)
LOCKSTEP_BYTES = 2**29
#: a sweep whose time estimate (a lower bound) is below this runs in this process: a
#: worker process takes seconds to load the compiled kernels
PARALLEL_MIN_SECONDS = 2.0
FIGURE = "figure.png"
RESULTS = "results.jsonl"


def _slim(metrics: dict) -> dict:
    """The metrics a sweep keeps in memory for the table and figure: the scalars (the
    per-episode lists go to results.jsonl only, as they grow with eval_episodes)."""
    return {k: v for k, v in metrics.items() if not isinstance(v, (list, dict))}


def _nothing(metrics: dict) -> dict:
    return {}


def _import_meanwhile(module: str) -> threading.Thread:
    """Import `module` on a thread of its own while this process waits for its workers, so
    that the figure's matplotlib import costs no wall time at the end. A failure is left
    for the real import to raise."""
    def target():
        with contextlib.suppress(Exception):
            importlib.import_module(module)

    thread = threading.Thread(target=target, name=f"import {module}", daemon=True)
    thread.start()
    return thread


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
                 out: str, quiet: bool = False, params: dict | None = None,
                 workers: int | None = None):
        self.task, self.algos, self.config, self.seeds, self.out = task, algos, config, seeds, out
        self.quiet, self.workers = quiet, workers
        self.dir = OutDir(out)
        self.results = ResultsFile(self.dir.file(RESULTS))
        self.conf_dict = cfg.to_dict(config)
        #: each algorithm's own parameters, and its runs' stored config (Config + those)
        self.params = {a: (params or {}).get(a) or algorithms.get(a).make_params() for a in algos}
        self.run_configs = {a: algorithms.run_config(config, self.params[a]) for a in algos}
        self.metrics: dict[str, dict[int, list[dict]]] = {a: {} for a in algos}
        self.ident: dict | None = None
        self._secs: dict[tuple[str, int], float] = {}  # wall time per (algo, iteration)
        self._rows: dict[str, int] = {a: 0 for a in algos}  # table rows printed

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
        self.dir.check_files([RESULTS, FIGURE, MANIFEST] + [
            name for a in self.algos if algorithms.get(a).learns for s in self.seeds
            for name in (self.checkpoint_name(a, s), self.checkpoint_name(a, s) + ".sha256")])
        self.ident = identity(self.task, self.conf_dict, sim)
        self.dir.claim(self.ident, adopt=lambda: self.results.load(self.ident, keep=_nothing))
        gone = self.dir.clean_temps()
        if gone:
            self._note(f"{self.out}: removed {len(gone)} temporary file(s) that an "
                       f"interrupted write left ({gone[0]}{', ...' if len(gone) > 1 else ''})")

    @staticmethod
    def checkpoint_name(algo: str, seed: int) -> str:
        """qnet-seed<S>.npz for DOP (the main job's), qnet-<algo>-seed<S>.npz for others."""
        return f"qnet-seed{seed}.npz" if algo == "dop" else f"qnet-{algo}-seed{seed}.npz"

    def save_checkpoint(self, algo: str, seed: int, data: bytes | None) -> None:
        """A run's checkpoint and its digest, before the run's last line is written."""
        if data is not None:
            checkpoints.save(self.dir.file(self.checkpoint_name(algo, seed)), data)

    def _run_checkpoint(self, run: Run) -> bytes | None:
        net = run.algorithm.checkpoint()
        if net is None:
            return None
        conf = self.run_configs[run.algo]
        return checkpoints.net_bytes(net, conf, checkpoints.run_identity(
            self.task, run.algo, run.seed, conf))

    # --- what is done, and what it costs ----------------------------------------------------
    def _finished(self, algo: str, seed: int, rows: dict, sim) -> bool:
        """All iterations stored and, for an algorithm that saves one, a sound checkpoint."""
        if len(rows) != self.config.iterations:
            return False
        if not algorithms.get(algo).learns:
            return True
        path = self.dir.file(self.checkpoint_name(algo, seed))
        ident = checkpoints.run_identity(self.task, algo, seed, self.run_configs[algo])
        problem = checkpoints.problem(path, ident, sim.obs_shape, sim.n_actions)
        if problem:
            self._note(f"{path}: {problem}; recomputing it from seed {seed}")
        return problem is None

    def _cost(self, sim, todo: dict[str, list[int]]) -> tuple[dict[str, int], int]:
        """Each algorithm's lockstep group size and the number of worker processes (1: in
        this process), from one memory estimate and one time estimate per algorithm."""
        ests, seconds = {}, 0.0
        for a, seeds in todo.items():
            what = f"{algorithms.label(a)} on {self.task}"
            ests[a] = validate.check_cost(self.config, sim, a, what=what)
            seconds += validate.run_seconds(self.config, sim, a) * len(seeds)
        available = memory.available_bytes()
        groups = {}
        for a, est in ests.items():
            size = LOCKSTEP_BYTES // max(est.per_run, 1)
            if available is not None:
                size = min(size, available // max(est.per_run, 1))
            groups[a] = int(max(1, min(len(todo[a]), size)))
        runs = sum(len(s) for s in todo.values())
        workers = self.workers
        if workers is None:
            workers = (os.cpu_count() or 1) if seconds >= PARALLEL_MIN_SECONDS else 1
        workers = min(workers, runs)
        if workers > 1 and ests:
            worst = max(ests.values(), key=lambda e: e.per_run)
            if available is not None:
                workers = min(workers, available // max(worst.per_run + worst.base, 1))
            workers = max(1, workers)
            if workers > 1:
                memory.check(dataclasses.replace(worst, runs=workers, processes=workers),
                             what=f"{workers} runs at once")
        return groups, max(1, workers)

    # --- writing what the runs made --------------------------------------------------------
    def write(self, rec: Record, old) -> None:
        """Append a new line, or check a stored one against it by digest; then keep its
        metrics for the table and the figure."""
        if old is None:
            self.results.append(rec.text)
        elif rec.digest != old.digest:
            raise RefdopError(
                f"{self.results.path}:{old.lineno}: resumed {rec.algo} seed {rec.seed} "
                f"iteration {rec.iteration} differs from the stored result (was the code or "
                "an installed package changed?); choose another --out")
        self.metrics[rec.algo].setdefault(rec.seed, []).append(_slim(rec.metrics))
        key = (rec.algo, rec.iteration)
        self._secs[key] = self._secs.get(key, 0.0) + rec.seconds
        self._print_rows(rec.algo)

    def _print_rows(self, algo: str) -> None:
        """Every table row of `algo` that every seed has reached, once, in order."""
        have = self.metrics[algo]
        while self._rows[algo] < self.config.iterations and all(
                len(have.get(s, ())) > self._rows[algo] for s in self.seeds):
            self._rows[algo] += 1
            i = self._rows[algo]
            self._say(report.row(algo, i, [have[s][i - 1] for s in self.seeds],
                                 self._secs.get((algo, i), 0.0)))

    def _keep_stored(self, algo: str, seed: int, rows: dict) -> None:
        """A finished run's stored lines, for the table and the figure."""
        self.metrics[algo][seed] = [rows[i].metrics for i in range(1, self.config.iterations + 1)]
        for i, row in rows.items():
            self._secs[(algo, i)] = self._secs.get((algo, i), 0.0) + row.seconds

    # --- in this process: lockstep ---------------------------------------------------------
    def _lockstep(self, algo: str, sim, seeds: list[int], stored, bar, ticker) -> None:
        """Run `seeds` in lockstep; each run is released after its last iteration."""
        I = self.config.iterations
        runs, gens = {}, {}
        for i in range(1, I + 1):
            for s in seeds:
                if i == 1:  # built when first needed: with I = 1, one run at a time
                    runs[s] = Run(sim, self.config, s, algo, self.params[algo])
                    gens[s] = runs[s].iterations(tick=ticker)
                ticker.start(f"{algo} seed {s} iteration {i}")
                rec = next(gens[s])
                r = make_record(self.task, algo, s, i, rec.metrics, rec.timing,
                                self.run_configs[algo])
                if i == I:  # before the last line, so a finished line implies its checkpoint
                    self.save_checkpoint(algo, s, self._run_checkpoint(runs[s]))
                self.write(r, stored[(algo, s)].get(i))
                bar.update(1)
                if i == I:  # the run is over: let its tree, network and dataset go
                    gens.pop(s).close()
                    del runs[s]

    # --- the sweep ---------------------------------------------------------------------------
    def run(self) -> None:
        with self.dir.lock():
            self._run()

    def _run(self) -> None:
        sim = make_sim(self.task, self.config)
        self._claim(sim)
        loaded = self.results.load(self.ident, keep=_slim, configs=self.run_configs)
        if self.results.dropped:
            self._note(f"{self.results.path}: dropped a torn last line (a write that was "
                       "interrupted); it is recomputed")
        stored = {(a, s): loaded.get((self.task, a, s), {}) for a in self.algos
                  for s in self.seeds}
        del loaded
        todo = {a: [] for a in self.algos}
        for a in self.algos:
            for s in self.seeds:
                if self._finished(a, s, stored[(a, s)], sim):
                    self._keep_stored(a, s, stored[(a, s)])
                else:
                    todo[a].append(s)
            done = [s for s in self.seeds if s not in todo[a]]
            if done:
                self._say(f"{algorithms.label(a)}: seeds {done} already finished in "
                          f"{self.out}; skipped")
        todo = {a: s for a, s in todo.items() if s}
        groups, workers = self._cost(sim, todo)
        I = self.config.iterations
        if len(self.seeds) < 10:
            self._say(f"{self.task}: {', '.join(self.algos)} x {len(self.seeds)} seeds "
                      f"({self.seeds[0]}..{self.seeds[-1]}), {I} iterations. The paper "
                      "averages 10 seeds; use --seeds 10 for that.")
        if workers > 1:
            self._say(f"{sum(map(len, todo.values()))} run(s) on {workers} worker processes")
        self._say(report.header())
        total = len(self.algos) * len(self.seeds) * I
        done_its = total - sum(map(len, todo.values())) * I
        # disable=None: no bar when stderr is not a terminal, so that an error or an
        # interruption is the first line there
        with tqdm(total=total, initial=done_its, desc=self.task, unit="it", file=sys.stderr,
                  disable=True if self.quiet else None, leave=False) as bar:
            for a in self.algos:
                self._print_rows(a)
            if workers > 1:
                from refdop.experiment.seeds import run_parallel

                _import_meanwhile("refdop.experiment.figure")
                run_parallel(self, [(a, s) for a, seeds in todo.items() for s in seeds],
                             stored, workers, bar)
            else:
                ticker = _Ticker(bar)
                for n, (a, seeds) in enumerate(todo.items(), 1):
                    for k in range(0, len(seeds), groups[a]):
                        self._lockstep(a, sim, seeds[k:k + groups[a]], stored, bar, ticker)
                    if n < len(todo):  # the figure grows with each algorithm
                        self.figure()
        self.figure()
        self._say(self.summary())

    def figure(self) -> str:
        from refdop.experiment.figure import make_figure

        path = self.dir.file(FIGURE)
        I = self.config.iterations
        by_algo = {a: [self.metrics[a][s] for s in self.seeds
                       if len(self.metrics[a].get(s, ())) == I]
                   for a in self.algos}
        by_algo = {a: v for a, v in by_algo.items() if v}
        if by_algo:
            buf = io.BytesIO()
            make_figure(self.task, by_algo, buf)
            write_atomic(path, buf.getvalue())
        return path

    def summary(self) -> str:
        return report.summary(self.task, self.algos, self.seeds, self.metrics, self.config,
                              self.results.path, self.dir.file(FIGURE))
