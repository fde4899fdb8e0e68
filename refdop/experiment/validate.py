"""The checks at the door: `seed`, `sim` and `config`, each one line of error, and the
cost of a run before it starts.

    check_run(sim, config, seed, algo) -> seed as an int      (harness.Run calls it first)
    check_bounds(config, params)       every integer key at most its MAXIMA (documented)
    check_seeds(first, count)          seeds in [0, 2**63), at most MAX_SEEDS of them
    run_seconds(config, sim, algo)     a lower bound of one run's compute time, in seconds
    check_cost(config, sim, algo, runs, processes)   memory (refdop.experiment.memory) and
                                       time: one line naming the key to lower when a run
                                       cannot fit, or would take more than MAX_RUN_SECONDS

The CLIs check their arguments with these before anything is built (refdop.run,
refdop.reproduce); the same checks stand at the door of the library (run_dop,
run_algorithm, harness.Run), where a wrong type would otherwise surface as a NumPy or
AttributeError message that does not name the argument, or worse, run: `seed=None`
draws fresh OS entropy and is not reproducible, and `seed=True` silently runs as seed 1.

The maxima are far above any run that finishes: they keep the estimates' arithmetic
finite and the simulator cheap to build (obs_size). Below them, the memory and time
estimates refuse what will not fit or not end: T or iterations at their maxima, for
instance, or passes = 10**9. The time estimate counts simulator steps (SIM_STEP_SECONDS
each) and the network's arithmetic (at FLOPS, a core's peak), so it is below the real
time; refusing above MAX_RUN_SECONDS only refuses what cannot be meant.
"""

from __future__ import annotations

import math

import numpy as np

from refdop.errors import RefdopError

#: the largest value of each integer key of refdop.config.Config
MAXIMA = {"H": 10**4, "M": 10**4, "iterations": 10**7, "T": 10**9, "rollout_cap": 10**6,
          "descents": 10**9, "batch_size": 10**7, "passes": 10**9, "conv_filters": 4096,
          "hidden": 2**20, "eval_episodes": 10**6, "eval_horizon": 10**6, "obs_size": 1024,
          "eval_descents": 10**9}
#: the largest value of an integer parameter of an algorithm's own
OWN_MAXIMUM = 10**9
MAX_SEED = 2**63 - 1
MAX_SEEDS = 10_000
MAX_RUN_SECONDS = 86400  # one day of one core for one run, at the very least
SIM_STEP_SECONDS = 1e-7  # one simulator transition, at the very least (nav's, jitted)
FLOPS = 6.4e10           # float32 multiply-adds per second of one 2 GHz AVX2 core, at peak


def _kind(v) -> str:
    return "None" if v is None else f"{type(v).__name__} {v!r}"


def _shown(v) -> str:
    """A value for an error line: a huge integer by its number of digits."""
    return f"an integer of {len(str(abs(v)))} digits" if isinstance(v, int) and \
        abs(v) >= 10**30 else repr(v)


def check_seed(seed, name: str = "seed") -> int:
    """seed as an int: an integer in [0, 2**63) (Python or NumPy), never bool, None, float,
    str or a sequence. Runs are deterministic only in their seed, so nothing is guessed."""
    if isinstance(seed, (bool, np.bool_)) or not isinstance(seed, (int, np.integer)):
        raise RefdopError(f"{name} must be a non-negative integer (the run's seed), "
                          f"got {_kind(seed)}")
    if not 0 <= seed <= MAX_SEED:
        raise RefdopError(f"{name} must be a non-negative integer (the run's seed) below "
                          f"2**63, got {_shown(int(seed))}")
    return int(seed)


def check_seeds(first: int, count: int) -> list[int]:
    """The seeds first .. first + count - 1, when count is in [1, MAX_SEEDS] and all of
    them are below 2**63; checked before the list is built."""
    if count < 1:
        raise RefdopError(f"--seeds must be an integer >= 1, got {count}")
    if count > MAX_SEEDS:
        raise RefdopError(f"--seeds must be an integer in [1, {MAX_SEEDS}], got {_shown(count)}")
    if first < 0:
        raise RefdopError(f"--seed must be an integer >= 0, got {first}")
    if first > MAX_SEED - count + 1:
        raise RefdopError(f"--seed must be an integer in [0, 2**63 - --seeds], got "
                          f"{_shown(first)}")
    return list(range(first, first + count))


def check_bounds(config, params=None) -> None:
    """Every integer key of `config` at most its MAXIMA, and of `params` (an algorithm's
    own parameters) at most OWN_MAXIMUM; one line naming the first one above."""
    import dataclasses

    for obj, top in ((config, MAXIMA), (params, None)):
        if obj is None:
            continue
        for f in dataclasses.fields(obj):
            v = getattr(obj, f.name)
            if isinstance(v, bool) or not isinstance(v, int):
                continue
            hi = OWN_MAXIMUM if top is None else top.get(f.name, OWN_MAXIMUM)
            if v > hi:
                raise RefdopError(f"{f.name} must be at most {hi}, got {_shown(v)}")


def check_sim(sim):
    """sim, when it is a sims.base.Simulator (e.g. sims.make('nav'))."""
    from sims.base import (
        Simulator,  # imported here: refdop.experiment.validate stays cheap to import
    )

    if not isinstance(sim, Simulator):
        raise RefdopError(f"sim must be a sims.base.Simulator (e.g. sims.make('nav')), "
                          f"got {_kind(sim)}")
    return sim


def check_config(config):
    """config, when it is a refdop.config.Config (e.g. refdop.config.preset('nav'))."""
    from refdop.config import Config

    if not isinstance(config, Config):
        raise RefdopError(f"config must be a refdop.config.Config (e.g. "
                          f"refdop.config.preset('nav')), got {_kind(config)}")
    return config


def _row_flops(c, shape: tuple[int, int, int], A: int) -> float:
    """Multiply-adds of one forward pass of Q_theta on one image (conv, then two layers)."""
    from refdop.nn.qnet import default_conv_stride, param_shapes

    stride = default_conv_stride(shape)
    p = param_shapes(shape, A, c.conv_filters, c.hidden, stride)
    out = ((shape[1] - 1) // stride + 1) * ((shape[2] - 1) // stride + 1)
    return 2.0 * (math.prod(p["conv.w"]) * out + math.prod(p["fc1.w"]) + math.prod(p["fc2.w"]))


def run_seconds(config, sim, algo: str = "dop") -> float:
    """A lower bound of one run's compute time (module docstring), in seconds: the search's
    and the evaluations' simulator steps, and for an algorithm of Algorithm 1 with a
    Q-network its inference on the searched states and its `passes` over D^{0:i} after
    every iteration i (a training row costs a forward pass and a backward pass, twice)."""
    from refdop import algorithms
    from refdop.experiment import memory

    c, A = config, sim.n_actions
    spec = algorithms.REGISTRY.get(algo)
    cand = A if spec is not None and spec.rule == "all" else 1
    I, per_descent = c.iterations, c.H * (cand + c.M * c.rollout_cap)
    search = float(c.T) * I * c.descents * per_descent
    episodes = float(c.eval_episodes) * c.eval_horizon * I
    planner = episodes * c.eval_descents * per_descent if c.eval_planner else 0.0
    seconds = (search + episodes + planner) * SIM_STEP_SECONDS
    if spec is not None and spec.learns and spec.rule:
        row = _row_flops(c, memory.obs_shape(c, sim), A)
        n = float(c.T) * c.descents * c.H * (1 + (c.M * c.rollout_cap if c.dataset_rollouts
                                                  else 0))
        train = c.passes * n * I * (I + 1) / 2
        infer = float(c.T) * I * c.descents * c.H * (1 + c.M * c.rollout_cap) + episodes
        seconds += (4 * train + infer) * row / FLOPS
    return seconds


def key_to_shorten(config, sim, algo: str) -> str:
    """The key to lower, as refdop.experiment.memory.key_to_lower picks it: among the
    integer keys whose halving shortens the estimate by at least a quarter as much as the
    best one does, the one furthest above its default."""
    from dataclasses import replace

    from refdop.config import Config
    from refdop.experiment import memory

    base, scored = run_seconds(config, sim, algo), []
    for k in ("passes", *memory.KEYS):
        v = getattr(config, k)
        if v >= 2:
            gain = base - run_seconds(replace(config, **{k: v // 2}), sim, algo)
            default = getattr(Config, k) or memory.native_obs_size(sim)
            scored.append((gain, v / default, k))
    if not scored:
        return "T"
    most = max(g for g, _, _ in scored)
    return max((r, k) for g, r, k in scored if g >= 0.25 * most)[1]


def check_time(config, sim, algo: str, what: str = "this run") -> float:
    """Refuse, in one line naming the key to lower, a run whose time estimate exceeds
    MAX_RUN_SECONDS; returns the estimate."""
    from refdop.experiment.memory import fmt_seconds

    s = run_seconds(config, sim, algo)
    if s > MAX_RUN_SECONDS:
        k = key_to_shorten(config, sim, algo)
        raise RefdopError(f"{what} would take at least {fmt_seconds(s)} of compute (a lower "
                          f"bound), more than the {fmt_seconds(MAX_RUN_SECONDS)} refdop "
                          f"accepts; lower {k} (now {getattr(config, k)})")
    return s


def check_cost(config, sim, algo: str, runs: int = 1, processes: int = 0,
               what: str = "this run"):
    """The memory estimate of `runs` runs at once in `processes` workers, checked
    (refdop.experiment.memory.check), then one run's time estimate (`check_time`)."""
    from refdop.experiment import memory

    est = memory.check(memory.estimate(config, sim, algo, runs, processes=processes),
                       what=what)
    check_time(config, sim, algo, what)
    return est


def check_run(sim, config, seed, algo: str = "dop", params=None) -> int:
    """Check one run's arguments in the order a reader sees them, then its bounds, memory
    and time (`check_cost`), unless a sweep checked them already in this process
    (refdop.experiment.memory.vouched); returns the seed as an int."""
    from refdop import algorithms
    from refdop.experiment import memory

    check_sim(sim)
    check_config(config)
    seed = check_seed(seed)
    algorithms.get(algo)  # one line naming the known algorithms
    check_bounds(config, params)
    if not memory.vouched(config, sim, algo):
        check_cost(config, sim, algo)
    return seed
