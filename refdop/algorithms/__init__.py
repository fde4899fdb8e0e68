"""The algorithms refdop compares, and the one registry every part of refdop reads.

Each entry (`AlgoSpec`) says how to build the algorithm and carries everything the
rest of refdop would otherwise decide by its name: its label and colour, its own
parameters, whether it learns a network, the parts of the memory estimate that
apply, the tasks the paper runs it on, and its role (the paper's method or a
baseline of its figures, a reference planner, a diagnostic). The search-based
algorithms are Algorithm 1 (refdop.algorithms.dop.Algorithm1) with a candidate rule
and a Learner; the others name an Algorithm class:

    name         built from                                   paper
    dop          Algorithm 1, 'admissible' + dop.DOPLearner   Algorithm 1
    vanilla-uct  Algorithm 1, 'all' + uct.TreeLearner         Sec. 4, UCT expanding every action
    random-uct   Algorithm 1, 'one-random' + uct.TreeLearner  Sec. 4, one random action per node
    qcp          Algorithm 1, 'admissible' + qcp.QCPLearner   Riccio et al. 2018, tabular Q
    dqn          dqn.DQN                                      Mnih et al. 2015
    td-search    td_search.TDSearch                           Silver, Sutton & Mueller 2012
    one-step     references.OneStep                           reference: one-step lookahead
    optimal      references.Optimal                           reference: the exact optimum
    dop-exact-q  Algorithm 1, 'admissible' + ExactLearner     diagnostic: DOP with Q*

Adding an algorithm is one `register(AlgoSpec(...))`: a rule plus a Learner class, or
an Algorithm class.
"""

from __future__ import annotations

import dataclasses
import importlib
from dataclasses import dataclass

from refdop import config as cfg
from refdop.algorithms.base import Algorithm, Keys, Learner, Rollout
from refdop.errors import RefdopError

#: the parts of refdop.experiment.memory's estimate
MEMORY_PARTS = ("tree", "evaluation", "planner", "dataset", "network", "Q cache")
ROLES = ("paper", "reference", "diagnostic")
TASKS = ("nav", "fetch", "handover")


def _load(target: str):
    module, name = target.split(":")
    return getattr(importlib.import_module(module), name)


@dataclass(frozen=True)
class AlgoSpec:
    """One registry entry. Targets are 'module:attribute' strings, imported on first use.

    Attributes:
        name, label, colour: the CLI name, the name in tables and figures, its colour.
        rule, learner: Algorithm 1 with this candidate rule of the search
            (refdop.search.RULES) and this Learner class; or
        algorithm: an Algorithm class of its own (then rule and learner are empty).
        params: the dataclass of its own parameters (its `--set` keys), or ''.
        learns: it trains a Q-network on aggregated data (its checkpoint is saved).
        memory: the parts of the memory estimate that apply (MEMORY_PARTS).
        tasks: the tasks whose figure in the paper shows it.
        role: 'paper' (the method and the baselines of the paper's figures),
            'reference' (a planner to measure the others by), 'diagnostic'.
    """

    name: str
    label: str
    colour: str
    rule: str = ""
    learner: str = ""
    algorithm: str = ""
    params: str = ""
    learns: bool = False
    memory: tuple[str, ...] = ("tree", "evaluation", "planner")
    tasks: tuple[str, ...] = TASKS
    role: str = "paper"

    def __post_init__(self) -> None:
        name = self.name
        if not name or "," in name or name != name.strip():
            raise RefdopError(f"algorithm name must be a non-empty word without commas, got "
                              f"{name!r}")
        if bool(self.algorithm) == bool(self.rule and self.learner):
            raise RefdopError(f"algorithm {name!r}: give either a rule and a learner, or an "
                              "algorithm class")
        bad = sorted(set(self.memory) - set(MEMORY_PARTS))
        if bad or self.role not in ROLES:
            raise RefdopError(f"algorithm {name!r}: memory parts must be among "
                              f"{', '.join(MEMORY_PARTS)} and role one of {', '.join(ROLES)}")

    @property
    def params_type(self) -> type | None:
        return _load(self.params) if self.params else None

    def make_params(self, assignments: list[str] = ()):
        """Its parameters with the `key=value` assignments applied (None if it has none)."""
        t = self.params_type
        if t is None:
            if assignments:
                raise RefdopError(f"{self.name} has no parameters of its own; got "
                                  f"{assignments[0]!r}")
            return None
        return cfg.with_overrides(t(), list(assignments))

    def build(self, sim, config, params, streams, keys: Keys) -> Algorithm:
        """The algorithm object of one run."""
        if self.algorithm:
            cls = _load(self.algorithm)
            if not (isinstance(cls, type) and issubclass(cls, Algorithm)):
                raise RefdopError(f"algorithm {self.name!r}: {self.algorithm} is not an "
                                  "Algorithm")
            return cls(sim, config, params, streams, keys)
        from refdop.algorithms.dop import Algorithm1

        return Algorithm1(sim, config, params, streams, keys, self.rule, self.learner)


REGISTRY: dict[str, AlgoSpec] = {}


def register(spec: AlgoSpec) -> AlgoSpec:
    """Add (or replace) an algorithm; returns its spec."""
    REGISTRY[spec.name] = spec
    return spec


def unregister(name: str) -> None:
    REGISTRY.pop(name, None)


def get(name: str) -> AlgoSpec:
    """The spec of `name`, or one error line listing the known algorithms."""
    if name not in REGISTRY:
        raise RefdopError(f"unknown algo {name!r}; choose from {', '.join(REGISTRY)}")
    return REGISTRY[name]


def names(role: str | None = None) -> tuple[str, ...]:
    """Registered names in registration order, optionally of one role."""
    return tuple(n for n, s in REGISTRY.items() if role is None or s.role == role)


def paper_algos(task: str) -> tuple[str, ...]:
    """The algorithms the paper's figure for `task` shows (role 'paper'), in order."""
    return tuple(n for n, s in REGISTRY.items() if s.role == "paper" and task in s.tasks)


def grid_algos(task: str) -> tuple[str, ...]:
    """What the reproduction runs on `task` by default: the paper's algorithms, then the
    reference planners and the diagnostics that `task` supports, in registry order."""
    return tuple(n for n, s in REGISTRY.items() if task in s.tasks)


def label(name: str) -> str:
    return REGISTRY[name].label if name in REGISTRY else name


def colour(name: str, k: int = 0) -> str:
    return REGISTRY[name].colour if name in REGISTRY else f"C{k}"


def split_sets(assignments: list[str], algos: list[str]) -> tuple[list[str], dict[str, list]]:
    """Route `--set key=value` assignments: Config's keys to the config, every other key
    to each algorithm of `algos` whose parameters have it. A key nobody has is one error
    line listing the known keys."""
    core_keys = set(cfg.field_names())
    core, own = [], {a: [] for a in algos}
    for a in assignments:
        key, _ = cfg.split_assignment(a)
        if key in core_keys:
            core.append(a)
            continue
        takers = [n for n in algos if get(n).params_type is not None
                  and key in cfg.field_names(get(n).params_type)]
        if not takers:
            known = list(cfg.field_names()) + [k for n in algos if get(n).params_type
                                               for k in cfg.field_names(get(n).params_type)]
            raise RefdopError(f"unknown config key {key!r}; known keys: {', '.join(known)}")
        for n in takers:
            own[n].append(a)
    return core, own


def from_run_config(algo: str, d: dict) -> tuple[cfg.Config, object]:
    """(Config, the algorithm's parameters) of a stored `run_config` dict, validated."""
    core = set(cfg.field_names())
    config = cfg.from_dict({k: v for k, v in d.items() if k in core})
    t = get(algo).params_type
    rest = {k: v for k, v in d.items() if k not in core}
    if t is None:
        if rest:
            raise RefdopError(f"unknown config key {sorted(rest)[0]!r} in stored config")
        return config, None
    return config, cfg.from_dict(rest, t)


def run_config(config: cfg.Config, params) -> dict:
    """The config of one run as stored (results lines, checkpoints): Config's keys and the
    algorithm's own parameters, in one flat dict (their keys never collide)."""
    out = cfg.to_dict(config)
    if params is not None:
        out.update(dataclasses.asdict(params))
    return out


register(AlgoSpec("dop", "DOP", "#d62728", rule="admissible",
                  learner="refdop.algorithms.dop:DOPLearner", learns=True, memory=MEMORY_PARTS))
register(AlgoSpec("vanilla-uct", "vanilla-UCT", "#1f77b4", rule="all",
                  learner="refdop.algorithms.uct:TreeLearner"))
register(AlgoSpec("random-uct", "random-UCT", "#2ca02c", rule="one-random",
                  learner="refdop.algorithms.uct:TreeLearner", tasks=("nav", "fetch")))
register(AlgoSpec("qcp", "Q-CP", "#9467bd", rule="admissible",
                  learner="refdop.algorithms.qcp:QCPLearner",
                  params="refdop.algorithms.qcp:QCPParams", tasks=("nav", "handover")))
register(AlgoSpec("dqn", "DQN", "#ff7f0e", algorithm="refdop.algorithms.dqn:DQN",
                  params="refdop.algorithms.dqn:DQNParams", learns=True,
                  memory=("evaluation", "dataset", "network", "Q cache"), tasks=("nav", "fetch")))
register(AlgoSpec("td-search", "TD-search", "#8c564b",
                  algorithm="refdop.algorithms.td_search:TDSearch",
                  params="refdop.algorithms.td_search:TDParams", memory=("evaluation",),
                  tasks=("nav", "fetch")))

# Not the paper's: planners to read the others against, and a diagnostic of DOP's halves
# (refdop.algorithms.references). The tasks are those whose states the exact solver
# enumerates, where it needs them.
register(AlgoSpec("one-step", "one-step", "#7f7f7f",
                  algorithm="refdop.algorithms.references:OneStep", memory=("evaluation",),
                  role="reference"))
register(AlgoSpec("optimal", "optimal", "#000000",
                  algorithm="refdop.algorithms.references:Optimal", memory=("evaluation",),
                  tasks=("nav", "fetch"), role="reference"))
register(AlgoSpec("dop-exact-q", "DOP exact-Q", "#e377c2", rule="admissible",
                  learner="refdop.algorithms.references:ExactLearner",
                  tasks=("nav", "fetch"), role="diagnostic"))

#: the algorithm whose explored states the tables divide by ("states / vanilla-UCT")
STATES_REFERENCE = "vanilla-uct"

__all__ = ["MEMORY_PARTS", "REGISTRY", "STATES_REFERENCE", "AlgoSpec", "Algorithm", "Keys",
           "Learner", "Rollout", "colour", "get", "grid_algos", "label", "names", "paper_algos",
           "register", "from_run_config", "run_config", "split_sets", "unregister"]
