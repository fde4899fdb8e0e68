"""The experiment harness: one run of one algorithm, timed, evaluated and recorded.

    run = Run(sim, config, seed, "dop")
    for record in run.iterations():       # one IterationRecord per iteration
        ...                               # record.metrics -> results.jsonl
    run.algorithm.checkpoint()            # what the sweep saves

The harness owns everything around an algorithm (refdop.algorithms.base): the seed
streams, state identity, the stopwatch, the evaluation calls, and the metrics of a
results line. `run_algorithm` runs one to the end; `run_dop` is DOP's shortcut.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Any

from refdop import algorithms
from refdop import config as cfg
from refdop.agent.policy import RandomPolicy
from refdop.algorithms.base import Algorithm, state_keys
from refdop.errors import RefdopError
from refdop.experiment.evaluate import evaluate
from refdop.experiment.validate import check_run
from refdop.seeding import make_streams


@dataclass
class IterationRecord:
    """What one iteration produced. `metrics` is deterministic; `timing` is wall time."""

    iteration: int
    metrics: dict[str, Any]
    timing: dict[str, float]


class Stopwatch:
    """Wall time of an iteration, split into named parts; the rest is 'search'."""

    def __init__(self):
        self.t0, self.parts = time.perf_counter(), {}

    @contextmanager
    def part(self, name: str):
        t = time.perf_counter()
        yield
        self.parts[name] = self.parts.get(name, 0.0) + time.perf_counter() - t

    def timing(self) -> dict[str, float]:
        total = time.perf_counter() - self.t0
        return dict(search=total - sum(self.parts.values()), **self.parts, total=total)


#: the diagnostics of Q against the exact Q*_gamma, per state set (refdop.experiment.
#: diagnostics.Diagnostics' fields), recorded as exact_<field>_<set>
EXACT_FIELDS = ("mae", "spearman", "recall", "regret", "greedy_optimal")
EXACT_SETS = ("visited", "eval")


def iteration_metrics(policy_ev: dict, planner_ev: dict | None, floor: float, counters: dict,
                      n_new: int, optimum: float | None = None,
                      exact: dict | None = None) -> dict[str, Any]:
    """The deterministic metrics of one iteration (results.jsonl's `metrics`).

    reward, reward_std, success, episode_rewards: the headline evaluation, the planner's
        when it ran (the paper's reading, PAPER_NOTES.md), else the greedy policy's;
    policy_* and planner_*: each evaluation on its own (planner_* None when off), with
        planner_states and planner_sim_calls the explored states and simulator steps per
        decision of the planner's searches;
    random_policy_reward and optimal_reward: a uniformly random policy and the exact
        optimum (refdop.exact; None where the states cannot be enumerated) on the same
        episodes and noise draws; gap_closed = (reward - random) / (optimal - random);
    exact_<field>_<set>: Q of the iteration's policy against Q*_gamma (EXACT_FIELDS over
        the states its training visited and the evaluation's states; None without Q or
        without an exact solver);
    planner_vs_onestep, planner_vs_optimal: with config.eval_disagreement, the shares of
        the planner's decisions that differ from the reference planners'
        (refdop.experiment.probe); budget_curve (set by Run.iterations, at the last
        iteration): the planner at each of config.eval_budgets (Run.budget_curve).
    """
    head = planner_ev if planner_ev is not None else policy_ev
    m = dict(reward=head["reward"], reward_std=head["reward_std"], success=head["success"],
             episode_rewards=head["episode_rewards"], random_policy_reward=floor,
             transitions=n_new, **counters)
    m["optimal_reward"] = optimum
    m["gap_closed"] = (None if optimum is None or optimum <= floor
                       else (head["reward"] - floor) / (optimum - floor))
    for s in EXACT_SETS:
        for f in EXACT_FIELDS:
            d = (exact or {}).get(s)
            m[f"exact_{f}_{s}"] = None if d is None else float(getattr(d, f))
    for name, ev in (("policy", policy_ev), ("planner", planner_ev)):
        for k in ("reward", "reward_std", "success"):
            m[f"{name}_{k}"] = None if ev is None else ev[k]
    m["planner_states"] = None if planner_ev is None else planner_ev["states_per_decision"]
    m["planner_sim_calls"] = None if planner_ev is None else planner_ev["sim_calls_per_decision"]
    for k in ("planner_vs_onestep", "planner_vs_optimal"):
        m[k] = None if planner_ev is None else planner_ev.get(k)
    return m


def _no_tick() -> None:
    pass


def make_sim(task: str, config: cfg.Config):
    """The simulator of `task` with the options `config` decides (noise, nav's reward)."""
    import sims

    return sims.make(task, **cfg.sim_options(task, config))


class Run:
    """One (algorithm, seed) run on `sim` with `config`. `algorithm` is the live object."""

    def __init__(self, sim, config: cfg.Config, seed: int, algo: str = "dop", params=None):
        seed = check_run(sim, config, seed, algo)
        spec = algorithms.get(algo)
        if params is None:
            params = spec.make_params()
        elif spec.params_type is None or not isinstance(params, spec.params_type):
            raise RefdopError(f"params of {algo} must be a {spec.params or 'None'}, got "
                              f"{type(params).__name__}")
        for name, want in cfg.sim_options(sim.name, config).items():
            have = getattr(sim, {"reward": "reward_mode"}.get(name, name), want)
            if name == "obs_size":
                have = sim.obs_shape[-1]
            if have != want:
                raise RefdopError(f"the simulator's {name} {have!r} differs from the config's "
                                  f"{want!r}; build it with "
                                  "refdop.experiment.harness.make_sim(task, config)")
        self.sim, self.config, self.seed, self.algo = sim, config, seed, algo
        self.params = params
        self.streams = make_streams(seed)
        self.algorithm: Algorithm = spec.build(sim, config, params, self.streams,
                                               state_keys(sim, config))

    def config_dict(self) -> dict:
        """The run's config as stored: Config's keys and the algorithm's own parameters."""
        return algorithms.run_config(self.config, self.params)

    def _evaluate(self, policy, actor: str = "policy", record_states: bool = False) -> dict:
        c = self.config
        return evaluate(self.sim, policy, c.eval_episodes, c.eval_horizon, self.streams.evaluation,
                        actor, tick=self.algorithm.tick, record_states=record_states)

    def exact(self):
        """The exact solution of this run's simulator and config (refdop.exact), or None
        where its states cannot be enumerated; solved once per process and kept."""
        if not hasattr(self, "_exact"):
            from refdop.exact import solve_config

            self._exact = solve_config(self.sim, self.config) if (
                self.sim.all_states() is not None) else None
        return self._exact

    def optimum(self) -> float | None:
        """The optimal policy's reward on the evaluation episodes, or None."""
        solution = self.exact()
        if solution is None:
            return None
        from refdop.agent.reference import OptimalPolicy

        return self._evaluate(OptimalPolicy(solution.finite))["reward"]

    def exact_diagnostics(self, i: int, eval_states) -> dict | None:
        """Q of iteration i's policy against Q*_gamma on the visited and evaluation states
        (refdop.experiment.diagnostics), or None without Q or an exact solver."""
        solution, algo = self.exact(), self.algorithm
        if solution is None:
            return None
        from refdop.experiment.diagnostics import diagnose_config

        out = {}
        for name, states in (("visited", algo.visited_states()), ("eval", eval_states)):
            if states is None or len(states) == 0:
                continue
            q = algo.q_values(states)
            if q is None:
                return None
            out[name] = diagnose_config(q, solution.q_star.rows(states), self.config, i)
        return out

    def evaluate_planner(self, i: int, descents: int | None = None,
                         probe: bool = False) -> dict | None:
        """The algorithm acting as a planner on the evaluation episodes (with `descents`
        per decision; None: config.eval_descents), or None when off. With `probe`, also
        its disagreement with the reference planners (refdop.experiment.probe)."""
        if not self.config.eval_planner:
            return None
        planner = self.algorithm.planner(i, descents)
        if planner is None:
            return None
        if probe:
            from refdop.experiment.evaluate import EVAL_CHILDREN
            from refdop.experiment.probe import DisagreementProbe
            from refdop.seeding import children

            seq = children(self.streams.evaluation, len(EVAL_CHILDREN))[-1]
            solution = self.exact()
            planner = DisagreementProbe(planner, self.sim, self.config.eval_horizon, seq,
                                        solution.finite if solution is not None else None)
        ev = self._evaluate(planner, "planner", record_states=True)
        n = max(planner.decisions, 1)
        out = dict(ev, states_per_decision=planner.states_explored / n,
                   sim_calls_per_decision=planner.sim_calls / n)
        if probe:
            out.update(planner.shares())
        return out

    def budget_curve(self, i: int) -> list[dict] | None:
        """The planner of iteration i at every budget of config.eval_budgets: [{descents,
        reward, reward_std, states_per_decision, sim_calls_per_decision}], or None."""
        budgets = [int(d) for d in self.config.eval_budgets.split(",") if d]
        if not budgets or not self.config.eval_planner:
            return None
        out = []
        for d in budgets:
            ev = self.evaluate_planner(i, d)
            if ev is None:
                return None
            out.append(dict(descents=d, reward=ev["reward"], reward_std=ev["reward_std"],
                            states_per_decision=ev["states_per_decision"],
                            sim_calls_per_decision=ev["sim_calls_per_decision"]))
        return out

    def iterations(self, tick: Callable[[], None] | None = None) -> Iterator[IterationRecord]:
        """Run every iteration, yielding its record; `tick()` is called inside iterations."""
        tick = tick or _no_tick
        algo = self.algorithm
        algo.tick = tick
        # The same evaluation episodes under a uniformly random policy: the floor to beat;
        # and under the optimal policy where it is known: the ceiling.
        floor = self._evaluate(RandomPolicy(self.sim.n_actions))["reward"]
        optimum = self.optimum()
        for i in range(1, self.config.iterations + 1):
            clock = Stopwatch()
            n_new = algo.collect(i, tick)
            with clock.part("train"):
                algo.update(i)
            algo.end_iteration(i)
            counters = algo.counters()  # before the planner runs: it must not move them
            with clock.part("eval_policy"):
                policy_ev = self._evaluate(algo.policy())
            with clock.part("eval_planner"):
                planner_ev = self.evaluate_planner(i, probe=self.config.eval_disagreement)
            with clock.part("exact"):
                states = planner_ev.pop("states") if planner_ev else None
                exact = self.exact_diagnostics(i, states)
            m = iteration_metrics(policy_ev, planner_ev, floor, counters, n_new, optimum, exact)
            m["budget_curve"] = None
            if i == self.config.iterations:
                with clock.part("budgets"):
                    m["budget_curve"] = self.budget_curve(i)
            yield IterationRecord(i, m, clock.timing())


@dataclass
class History:
    """A finished run: its records and the live algorithm (policy, network, dataset)."""

    task: str
    algo: str
    seed: int
    config: cfg.Config
    algorithm: Algorithm
    records: list[IterationRecord] = field(default_factory=list)

    @property
    def policy(self):
        return self.algorithm.policy()

    @property
    def net(self):
        return self.algorithm.checkpoint()

    @property
    def dataset(self):
        return self.algorithm.dataset


def iterate_run(sim, config: cfg.Config, seed: int, algo: str = "dop",
                tick: Callable[[], None] | None = None, params=None
                ) -> Iterator[IterationRecord]:
    """The records of one run, one per iteration, as they are produced."""
    return Run(sim, config, seed, algo, params).iterations(tick)


def run_algorithm(sim, config: cfg.Config, seed: int, algo: str = "dop",
                  callback: Callable[[IterationRecord], None] | None = None,
                  params=None) -> History:
    """Run `algo` to the end; `callback(record)` is called after every iteration.
    `params`: the algorithm's own parameters (its registry entry's dataclass; default
    values when None)."""
    run = Run(sim, config, seed, algo, params)
    history = History(task=sim.name, algo=algo, seed=seed, config=config,
                      algorithm=run.algorithm)
    for rec in run.iterations():
        history.records.append(rec)
        if callback is not None:
            callback(rec)
    return history


def run_dop(sim, config: cfg.Config, seed: int,
            callback: Callable[[IterationRecord], None] | None = None) -> History:
    """Algorithm 1 (DOP) on `sim` with `config` and run seed `seed`."""
    return run_algorithm(sim, config, seed, "dop", callback)


def save_checkpoint(path: str, run: Run) -> bool:
    """Save the run's network to `path` if its algorithm has one; True when saved."""
    net = run.algorithm.checkpoint()
    if net is None:
        return False
    from refdop.nn.checkpoint import save_checkpoint as save

    save(path, net, config=run.config_dict(),
         extra=dict(task=run.sim.name, seed=run.seed, algo=run.algo))
    return True
