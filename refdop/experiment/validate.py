"""The Python API's checks at the door: `seed`, `sim` and `config`, each one line of error.

    check_run(sim, config, seed, algo) -> seed as an int

(refdop.experiment.harness.Run calls it first.)

The CLI parses and checks its own arguments (refdop.run); these checks are for callers
of the library (run_dop, run_algorithm, harness.Run), where a wrong type would
otherwise surface as a NumPy or AttributeError message that does not name the argument,
or worse, run: `seed=None` draws fresh OS entropy and is not reproducible, and
`seed=True` silently runs as seed 1. Every error is a RefdopError (refdop.errors).
"""

from __future__ import annotations

import numpy as np

from refdop.errors import RefdopError


def _kind(v) -> str:
    return "None" if v is None else f"{type(v).__name__} {v!r}"


def check_seed(seed, name: str = "seed") -> int:
    """seed as an int: a non-negative integer (Python or NumPy), never bool, None, float,
    str or a sequence. Runs are deterministic only in their seed, so nothing is guessed."""
    if isinstance(seed, (bool, np.bool_)) or not isinstance(seed, (int, np.integer)):
        raise RefdopError(f"{name} must be a non-negative integer (the run's seed), "
                          f"got {_kind(seed)}")
    if seed < 0:
        raise RefdopError(f"{name} must be a non-negative integer (the run's seed), got {seed}")
    return int(seed)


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


def check_run(sim, config, seed, algo: str = "dop") -> int:
    """Check one run's arguments in the order a reader sees them, then refuse a config
    whose estimated memory does not fit (refdop.experiment.memory); returns the seed as an int."""
    from refdop import algorithms
    from refdop.experiment import memory

    check_sim(sim)
    check_config(config)
    seed = check_seed(seed)
    algorithms.get(algo)  # one line naming the known algorithms
    memory.check(memory.estimate(config, sim, algo))
    return seed
