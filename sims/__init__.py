"""The three scenarios of the paper as small 2D simulators (Sec. 4.2-4.4).

Every simulator follows `sims.base.Simulator`. `make(task)` builds one by name.
`import sims` also registers them with Gymnasium, as `refdop/Nav-v0`, `refdop/Fetch-v0`
and `refdop/Handover-v0` (`GYM_IDS`; the environment is `sims.gym_env.SimEnv`).
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING

from sims.errors import SimulatorError

if TYPE_CHECKING:
    from sims.base import Simulator

#: task name -> "module:class"; imported lazily so that `import sims` stays cheap.
TASKS = {
    "nav": "sims.nav:Nav",
    "fetch": "sims.fetch:Fetch",
    "handover": "sims.handover:Handover",
}


#: Gymnasium id -> (task, step limit). `import sims` registers them by entry-point string
#: (nothing of the simulators is imported until `gymnasium.make`); the step limit is the
#: `max_episode_steps` of the registration, applied by Gymnasium's TimeLimit wrapper.
GYM_IDS = {
    "refdop/Nav-v0": ("nav", 100),
    "refdop/Fetch-v0": ("fetch", 100),
    "refdop/Handover-v0": ("handover", 100),
}


def _register_gym_ids() -> None:
    from gymnasium.envs.registration import register, registry

    for env_id, (task, limit) in GYM_IDS.items():
        if env_id not in registry:
            register(id=env_id, entry_point="sims.gym_env:make_env", kwargs={"task": task},
                     max_episode_steps=limit)


def __getattr__(name: str):
    # `Simulator` on first use: sims.base imports Numba, which `import sims` must not.
    if name == "Simulator":
        from sims.base import Simulator

        return Simulator
    raise AttributeError(f"module 'sims' has no attribute {name!r}")


def make(task: str, **kwargs) -> Simulator:
    """Build the simulator of `task` ('nav', 'fetch' or 'handover')."""
    if task not in TASKS:
        raise SimulatorError(f"unknown task {task!r}; choose one of {', '.join(TASKS)}")
    module, cls = TASKS[task].split(":")
    return getattr(importlib.import_module(module), cls)(**kwargs)


_register_gym_ids()

__all__ = ["GYM_IDS", "Simulator", "TASKS", "make"]
