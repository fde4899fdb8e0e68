"""The algorithms refdop compares, and the one registry every part of refdop reads.

Each name maps to its class (imported lazily), its label and its colour. The CLI,
the sweep, the figures, the DOT export and the tests read this registry; adding an
algorithm is one module (a subclass of `Algorithm`) plus one `register` line here.

    name         class                                       paper
    dop          refdop.algorithms.dop.DOP                              Algorithm 1
    vanilla-uct  refdop.algorithms.uct.VanillaUCT            Sec. 4, UCT expanding every action
    random-uct   refdop.algorithms.uct.RandomUCT             Sec. 4, one random action per node
    qcp          refdop.algorithms.qcp.QCP                   Riccio et al. 2018, tabular Q
    dqn          refdop.algorithms.dqn.DQN                   Mnih et al. 2015
    td-search    refdop.algorithms.td_search.TDSearch        Silver, Sutton & Mueller 2012
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass

from refdop.algorithms.base import Algorithm, Keys
from refdop.errors import RefdopError


@dataclass(frozen=True)
class AlgoSpec:
    """One registry entry: `target` is 'module:Class', imported on first use."""

    name: str
    target: str
    label: str
    colour: str

    @property
    def cls(self) -> type[Algorithm]:
        module, name = self.target.split(":")
        cls = getattr(importlib.import_module(module), name)
        if not (isinstance(cls, type) and issubclass(cls, Algorithm)):
            raise RefdopError(f"algorithm {self.name!r}: {self.target} is not an Algorithm")
        return cls


REGISTRY: dict[str, AlgoSpec] = {}


def register(name: str, target: str, label: str, colour: str) -> AlgoSpec:
    """Add (or replace) the algorithm `name`; returns its spec."""
    if not name or "," in name or name != name.strip():
        raise RefdopError(f"algorithm name must be a non-empty word without commas, got {name!r}")
    REGISTRY[name] = spec = AlgoSpec(name, target, label, colour)
    return spec


def unregister(name: str) -> None:
    REGISTRY.pop(name, None)


def get(name: str) -> AlgoSpec:
    """The spec of `name`, or one error line listing the known algorithms."""
    if name not in REGISTRY:
        raise RefdopError(f"unknown algo {name!r}; choose from {', '.join(REGISTRY)}")
    return REGISTRY[name]


def names() -> tuple[str, ...]:
    return tuple(REGISTRY)


def label(name: str) -> str:
    return REGISTRY[name].label if name in REGISTRY else name


def colour(name: str, k: int = 0) -> str:
    return REGISTRY[name].colour if name in REGISTRY else f"C{k}"


register("dop", "refdop.algorithms.dop:DOP", "DOP", "#d62728")
register("vanilla-uct", "refdop.algorithms.uct:VanillaUCT", "vanilla-UCT", "#1f77b4")
register("random-uct", "refdop.algorithms.uct:RandomUCT", "random-UCT", "#2ca02c")
register("qcp", "refdop.algorithms.qcp:QCP", "Q-CP", "#9467bd")
register("dqn", "refdop.algorithms.dqn:DQN", "DQN", "#ff7f0e")
register("td-search", "refdop.algorithms.td_search:TDSearch", "TD-search", "#8c564b")

__all__ = ["REGISTRY", "AlgoSpec", "Algorithm", "Keys", "colour", "get", "label", "names",
           "register", "unregister"]
