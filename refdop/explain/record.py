"""Run Algorithm 1 up to one search call, trace that call, and record the UPDATE after it.

    rec = record("nav", seed=0, iteration=2, step=1)
    rec.call      # CallRecord: UCT_DOP(s_t) at iteration 2, t = 1, traced
    rec.update    # UpdateRecord: that iteration's Q_theta.UPDATE, as q_update ran it

The run is the harness's own (refdop.experiment.harness.Run builds the algorithm, its
seed streams and state keys), driven as `Run.iterations` drives it: collect, update,
end_iteration. Only the evaluations are left out: they draw from their own stream and
never touch what training reads (tests/test_explain.py checks that the numbers equal a
run through `Run.iterations`). Nothing is re-implemented: the recorder wraps methods of
the live objects, on the instances, for as long as it needs them:

    search.run             the t-th call of iteration i runs with trace=True; the tree
                           before it and the Q rows it read are copied
    search.start_iteration counts iterations and calls
    sim.step               the step of Alg. 1 line 1 that produced s_t
    learner.aggregate      |D^{0:i}| before and after line 3
    learner.update         Q_theta(s_t, .) before and after the UPDATE
    dataset.batches        the first mini-batch of the UPDATE
    net.td_loss_and_grads  every mini-batch loss (Eq. 1); for the first, net.td_targets
                           and the net.q_values it calls give y_b and max_a' Q(s'_b, a')
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field

import numpy as np

from refdop import config as cfg
from refdop.errors import RefdopError
from refdop.experiment.harness import Run, make_sim
from refdop.nn.images import to_float_obs
from refdop.search import QRows, SearchParams, SearchResult, Tree

TASKS = ("nav", "fetch", "handover")


@dataclass
class CallRecord:
    """One traced search call UCT_DOP(s_t, lambda_i, eps_A) and what surrounds it.

    s_t int64 [S]; before: (s_{t-1}, a_{t-1}, after_reset) of Alg. 1 line 1; result: the
    call's SearchResult (trace, uniforms U [D, H, W], executed); tree_before / tree_after:
    copies of the run's tree; rows / qr_rows: frozen copies of the Q tables after the call
    (every row it read; qr_rows None when the roll-outs read `rows`); q_row float64 [A]:
    the row Q_theta(s_t, .) the search read; data_before / data_after: |D^{0:i}|."""

    iteration: int
    step: int
    lam: float
    rule: str
    rollout: str
    params: SearchParams
    s_t: np.ndarray
    before: tuple | None
    result: SearchResult
    tree_before: Tree
    tree_after: Tree
    rows: QRows | None
    qr_rows: QRows | None
    q_row: np.ndarray | None
    data_before: int
    data_after: int | None = None


@dataclass
class UpdateRecord:
    """Q_theta.UPDATE(D^{0:i}, alpha, gamma) as refdop.nn.train.q_update ran it.

    losses float [steps]: Eq. 1 on each mini-batch, before its Adam step; batch: the first
    mini-batch (actions, rewards, terminals [B]; next_max: max_a' Q(s'_b, a') and y: the
    targets, as td_targets computed them; q_sa: Q(s_b, a_b) before the step, by
    q_values); q_before / q_after float64 [A]: Q_theta(s_t, .) around the UPDATE."""

    n_data: int
    batch_size: int
    passes: int
    losses: list[float] = field(default_factory=list)
    loss: float | None = None
    batch: dict | None = None
    q_before: np.ndarray | None = None
    q_after: np.ndarray | None = None


@dataclass
class Recording:
    task: str
    seed: int
    config: cfg.Config
    sim: object
    call: CallRecord
    update: UpdateRecord | None
    overrides: tuple[str, ...] = ()


class _Stop(Exception):
    """Raised by the recorder once it has all it needs (an UPDATE inside collect)."""


def _no_tick() -> None:
    pass


def frozen_rows(rows: QRows | None) -> QRows | None:
    """An independent copy of a Q table that refuses to compute a row: a replay that
    reads only rows the call read never needs its network."""
    if rows is None:
        return None
    out = copy.copy(rows)
    for name, value in vars(rows).items():
        if isinstance(value, np.ndarray):
            setattr(out, name, value.copy())

    def refuse(states):
        raise RuntimeError("the replay needed a Q row the traced call never read")

    out.q_fn = refuse
    return out


def q_of(net, sim, state) -> np.ndarray:
    """Q_theta(s, .) float64 [A] by the network itself (QNetwork.q_values)."""
    obs = to_float_obs(sim.observe_u8(state)[None])
    return np.asarray(net.q_values(obs)[0], np.float64)


class Recorder:
    """Wraps the live objects of a Run (module docstring) to record one call and the
    UPDATE after it; `uninstall()` removes every wrapper."""

    def __init__(self, run: Run, iteration: int, step: int):
        self.run, self.target = run, (iteration, step)
        algo = run.algorithm
        self.search, self.learner, self.sim = algo.search, algo.learner, run.sim
        self.i = self.t = 0
        self.last_step: tuple | None = None
        self.after_reset = False
        self.call: CallRecord | None = None
        self.update: UpdateRecord | None = None
        self._wrapped: list[tuple[object, str]] = []
        self._wrap(self.search, "run", self._run)
        self._wrap(self.search, "start_iteration", self._start_iteration)
        self._wrap(self.sim, "step", self._step)
        self._wrap(self.sim, "reset", self._reset)

    def _wrap(self, obj, name: str, fn) -> None:
        original = getattr(obj, name)
        setattr(obj, name, lambda *a, **k: fn(original, *a, **k))
        self._wrapped.append((obj, name))

    def _unwrap(self, obj, name: str) -> None:
        if (obj, name) in self._wrapped:
            self._wrapped.remove((obj, name))
            delattr(obj, name)

    def uninstall(self) -> None:
        for obj, name in list(self._wrapped):
            self._unwrap(obj, name)

    # --- Alg. 1 lines 1-3 ------------------------------------------------------------------
    def _start_iteration(self, original):
        self.i, self.t = self.i + 1, 0
        return original()

    def _reset(self, original, rng):
        self.after_reset = True
        return original(rng)

    def _step(self, original, s, a, rng):
        out = original(s, a, rng)
        self.last_step = (np.array(s, copy=True), int(a), self.after_reset)
        self.after_reset = False
        return out

    def _run(self, original, s_t, lam, rng, q=None, rollout="random", qr=None, trace=False):
        self.t += 1
        if (self.i, self.t) != self.target:
            return original(s_t, lam, rng, q=q, rollout=rollout, qr=qr, trace=trace)
        search, data = self.search, self.learner.data
        tree_before = copy.deepcopy(search.tree)
        result = original(s_t, lam, rng, q=q, rollout=rollout, qr=qr, trace=True)
        rows = frozen_rows(q)
        q_row = None
        if rows is not None:
            found = rows.find(self.sim.keys(np.asarray(s_t)[None]))[0]
            q_row = rows.values[found].copy() if found >= 0 else None
        self.call = CallRecord(
            self.i, self.t, float(lam), search.rule, rollout, search.params,
            np.array(s_t, copy=True), self.last_step, result, tree_before,
            copy.deepcopy(search.tree), rows, frozen_rows(qr) if qr is not q else None,
            q_row, len(data))
        self._wrap(self.learner, "aggregate", self._aggregate)
        self._wrap(self.learner, "update", self._update)
        return result

    def _aggregate(self, original, batch):
        original(batch)
        self.call.data_after = len(self.learner.data)
        self._unwrap(self.learner, "aggregate")

    # --- the UPDATE --------------------------------------------------------------------------
    def _update(self, original, i, tick=None):
        learner, c = self.learner, self.run.config
        net, data = learner.net, learner.data
        rec = UpdateRecord(len(data), c.batch_size, c.passes)
        rec.q_before = q_of(net, self.sim, self.call.s_t)
        state = {"first": None, "next_q": None, "y": None, "in_targets": False}

        def batches(orig, *a, **k):
            for b in orig(*a, **k):
                if state["first"] is None:
                    state["first"] = b
                yield b

        def q_values(orig, obs):
            out = orig(obs)
            if state["in_targets"]:
                state["next_q"] = np.array(out, copy=True)
            return out

        def td_targets(orig, *a, **k):
            state["in_targets"] = True
            try:
                state["y"] = np.array(orig(*a, **k), np.float64)
                return state["y"]
            finally:
                state["in_targets"] = False

        def td_loss(orig, batch, *a, **k):
            first = batch is state["first"] and rec.batch is None
            if first:  # read only: the network's forward pass, before the step
                q_sa = np.asarray(net.q_values(batch.obs), np.float64)
                self._wrap(net, "td_targets", td_targets)
                self._wrap(net, "q_values", q_values)
            loss, grads = orig(batch, *a, **k)
            if first:
                self._unwrap(net, "td_targets")
                self._unwrap(net, "q_values")
                rows = np.arange(len(batch.actions))
                rec.batch = dict(
                    actions=np.array(batch.actions), rewards=np.array(batch.rewards, np.float64),
                    terminals=np.array(batch.terminals, bool),
                    next_max=np.asarray(state["next_q"], np.float64).max(axis=1),
                    y=state["y"], q_sa=q_sa[rows, batch.actions])
            rec.losses.append(float(loss))
            return loss, grads

        self._wrap(data, "batches", batches)
        self._wrap(net, "td_loss_and_grads", td_loss)
        try:
            original(i, tick)
        finally:
            self._unwrap(data, "batches")
            self._unwrap(net, "td_loss_and_grads")
            self._unwrap(learner, "update")
        rec.loss = learner.loss if rec.losses else None
        rec.q_after = q_of(net, self.sim, self.call.s_t)
        self.update = rec
        if c.update == "step":
            raise _Stop


def check_target(config: cfg.Config, iteration, step) -> tuple[int, int]:
    """(iteration, step), or one error line naming the allowed range."""
    for name, v, hi, key in (("iteration", iteration, config.iterations, "iterations"),
                             ("step", step, config.T, "T")):
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or not 1 <= v <= hi:
            raise RefdopError(f"--{name} must be an integer in [1, {hi}] (the config's {key}), "
                              f"got {v!r}")
    return int(iteration), int(step)


def make_config(task: str, overrides=()) -> cfg.Config:
    """The task's preset with `--set key=value` overrides, or one error line."""
    if task not in TASKS:
        raise RefdopError(f"unknown task {task!r}; choose one of {', '.join(TASKS)}")
    return cfg.with_overrides(cfg.preset(task), list(overrides))


def record(task: str, seed: int = 0, iteration: int = 2, step: int = 1, overrides=()
           ) -> Recording:
    """Algorithm 1 on `task` with run seed `seed` up to the UPDATE of `iteration`, the
    `step`-th search call of that iteration traced (module docstring)."""
    c = make_config(task, overrides)
    iteration, step = check_target(c, iteration, step)
    sim = make_sim(task, c)
    run = Run(sim, c, seed, "dop")
    algo = run.algorithm
    rec = Recorder(run, iteration, step)
    try:
        for i in range(1, iteration + 1):
            algo.collect(i, _no_tick)
            algo.update(i)
            if i < iteration:
                algo.end_iteration(i)
    except _Stop:
        pass
    finally:
        rec.uninstall()
    if rec.call is None:
        raise RefdopError(f"iteration {iteration} made no search call number {step}")
    return Recording(task, run.seed, c, sim, rec.call, rec.update, tuple(overrides))
