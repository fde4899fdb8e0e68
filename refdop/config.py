"""All of DOP's meta-parameters, in one frozen, validated dataclass.

The defaults are the paper's values (Sec. 4.1) wherever the paper gives one and our
network can use it (Adam's alpha cannot: PAPER_NOTES.md, "Deviations"). Every
parameter the paper leaves open is here too, with its default; PAPER_NOTES.md gives
the reason for each such choice. Use `preset(task)` for the per-task values and
`with_overrides(config, ["key=value", ...])` for the CLI's `--set`.
"""

from __future__ import annotations

import dataclasses
import math
import re
from dataclasses import dataclass, field
from typing import Any

from refdop.errors import RefdopError


def param(default: Any, doc: str, *, lo: float | None = None, hi: float | None = None,
          lo_open: bool = False, hi_open: bool = False, choices: tuple[str, ...] = (),
          pattern: tuple[str, str] | None = None) -> Any:
    """A config field: its default, one-line doc and allowed range (kept in metadata).
    A text field that is not a choice gives `pattern`: (regular expression, its
    description in words).

    Config and every algorithm's own parameters dataclass (refdop.algorithms) declare
    their fields with it, and `Validated` checks them all the same way."""
    meta = dict(doc=doc, lo=lo, hi=hi, lo_open=lo_open, hi_open=hi_open, choices=choices,
                pattern=pattern)
    return field(default=default, metadata=meta)


_f = param


@dataclass(frozen=True)
class Validated:
    """Base of every frozen parameters dataclass: each field is checked against the range
    its `param` declares, and a bad value raises one RefdopError line naming it."""

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            _check(f, getattr(self, f.name))


@dataclass(frozen=True)
class Config(Validated):
    """DOP's meta-parameters. Paper values first (Sec. 4.1), then what the paper leaves open.

    The baselines' own parameters (DQN's replay size, TD-search's step size, Q-CP's
    learning rate, ...) are not here: each algorithm declares them in a dataclass of its
    own, which its registry entry names (refdop.algorithms.AlgoSpec.params)."""

    # --- the paper's meta-parameters (Sec. 4.1) --------------------------------------------
    H: int = _f(4, "UCT horizon: executed depth of each search call (Sec. 4.1)", lo=1)
    M: int = _f(3, "roll-outs run from each executed search state (Sec. 4.1)", lo=1)
    lambda0: float = _f(0.5, "initial max-Q multiplier lambda of Eq. 2 (Sec. 4.1)",
                        lo=0.0, hi=1.0, hi_open=True)
    eps_A: float = _f(0.3, "exploration term eps_A of Eq. 2: offset or probability (Sec. 4.1)",
                      lo=0.0, hi=1.0)
    C: float = _f(0.7, "UCB exploration constant C of Eq. 3 (Sec. 4.1)", lo=0.0)
    lr: float = _f(3e-3, "Adam learning rate alpha; the paper's 0.15 (handover 0.2) diverges "
                   "here, see PAPER_NOTES.md", lo=0.0, lo_open=True)
    gamma: float = _f(0.8, "discount factor gamma (Sec. 4.1)", lo=0.0, hi=1.0, hi_open=True)
    noise: float = _f(0.05, "probability that an action's outcome is randomised (Sec. 4.1)",
                      lo=0.0, hi=1.0)
    iterations: int = _f(10, "DOP iterations I (nav 10, fetch 7, handover 3; Sec. 4.2-4.4)", lo=1)

    # --- what the paper leaves open (reasons in PAPER_NOTES.md) -----------------------------
    T: int = _f(10, "policy-execution timesteps per iteration; one search call each (Alg. 1)",
                lo=1)
    rollout_cap: int = _f(10, "longest roll-out, in steps, when no terminal state is reached "
                          "(0: no roll-outs, a leaf is worth 0)", lo=0)
    rollout_policy: str = _f("greedy", "roll-outs epsilon-greedy on pi^{i-1} ('greedy', Sec. 3.2 "
                             "step 2c) or uniformly 'random'", choices=("greedy", "random"))
    rollout_eps: float = _f(0.1, "epsilon of the epsilon-greedy roll-out policy on pi^{i-1}",
                            lo=0.0, hi=1.0)
    lambda_step: float = _f(0.05, "lambda_i = min(lambda0 + lambda_step*(i-1), lambda_max)",
                            lo=0.0)
    lambda_max: float = _f(0.95, "cap of the lambda schedule (kept below 1)",
                           lo=0.0, hi=1.0, hi_open=True)
    eps_mode: str = _f("probability", "reading of eps_A: 'probability' (Alg. 1) or 'offset' "
                       "(Eq. 2 as printed)", choices=("offset", "probability"))
    descents: int = _f(1, "descents of depth H from s_t per search call", lo=1)
    update: str = _f("iteration", "when Q_theta.UPDATE runs: once per 'iteration' or every 'step'",
                     choices=("iteration", "step"))
    dataset_rollouts: bool = _f(False, "also aggregate roll-out transitions, not only the H "
                                "executed ones")
    batch_size: int = _f(32, "mini-batch size of the Q update", lo=1)
    passes: int = _f(20, "passes over D^{0:i} per UPDATE ('until the dataset is exhaustively "
                     "used'; PAPER_NOTES.md)",
                     lo=1)
    terminal: str = _f("absorbing", "TD target at a terminal s': 'absorbing' r/(1-gamma) or "
                       "'mask' r", choices=("absorbing", "mask"))
    pi0: str = _f("random", "initial policy pi^0: uniform 'random', or 'greedy' in the "
                  "untrained network", choices=("random", "greedy"))
    beta1: float = _f(0.9, "Adam first-moment decay (Kingma & Ba default)",
                      lo=0.0, hi=1.0, hi_open=True)
    beta2: float = _f(0.999, "Adam second-moment decay (Kingma & Ba default)",
                      lo=0.0, hi=1.0, hi_open=True)
    adam_eps: float = _f(1e-8, "Adam denominator epsilon (Kingma & Ba default)",
                         lo=0.0, lo_open=True)
    grad_clip: float = _f(0.0, "global-norm gradient clip; 0 turns it off", lo=0.0)
    conv_filters: int = _f(8, "filters of the 3x3 convolution (Sec. 3.1 gives no size)", lo=1)
    hidden: int = _f(64, "units of the dense ReLU layer (Sec. 3.1 gives no size)", lo=1)
    key: str = _f("exact", "state identity for counting: 'exact' key or 'image' (xi, Sec. 3.2)",
                  choices=("exact", "image"))
    xi: float = _f(0.05, "image comparison threshold xi: max pixel difference, in [0, 1] units",
                   lo=0.0, lo_open=True, hi=1.0)
    eval_episodes: int = _f(20, "evaluation start states, fixed and seeded, shared by all algos",
                            lo=1)
    eval_horizon: int = _f(20, "steps of each greedy evaluation episode", lo=1)
    obs_size: int = _f(0, "side of the square observation image in pixels; 0 keeps the "
                       "simulator's own default (nav 16, fetch and handover 32)", lo=0)
    nav_reward: str = _f("linear", "nav's reward: the paper's shaped 'linear' 1 - D/18 or "
                         "'inverse' 1/(1 + D) (PAPER_NOTES.md), or 'sparse' 1 at the goal "
                         "and 0 elsewhere (not the paper's: docs/study-sparse-nav.md)",
                         choices=("linear", "inverse", "sparse"))
    eval_planner: bool = _f(True, "also evaluate each algorithm as a planner: it acts "
                            "through its own search at every step (Sec. 4.1)")
    eval_descents: int = _f(3, "descents of each planner-evaluation search, one fresh search "
                            "per decision, the same budget for every algorithm", lo=1)
    eval_root: str = _f("mean", "planner's action at the root: best 'mean' backed-up return, "
                        "most 'visits', or best sampled immediate 'reward' over the root's "
                        "expanded edges (not the paper's)",
                        choices=("mean", "visits", "reward"))
    eval_budgets: str = _f("", "after the last iteration, also evaluate the planner with each "
                           "of these eval_descents, e.g. '1,2,3,5,10,30' (the budget curve)",
                           pattern=(r"(|[1-9][0-9]{0,3}(,[1-9][0-9]{0,3}){0,15})",
                                    "'' or up to 16 comma-separated integers in [1, 9999]"))
    eval_disagreement: bool = _f(False, "record how often the planner's action differs from "
                                 "one-step lookahead's and from the optimal action")

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.lambda_max < self.lambda0:
            raise RefdopError(f"lambda_max must be >= lambda0 = {self.lambda0:g}, "
                              f"got {self.lambda_max!r}")


def _describe(f: dataclasses.Field) -> str:
    """The allowed range of a field, in words, for error messages and --help."""
    m = f.metadata
    if m["choices"]:
        return "one of " + ", ".join(repr(c) for c in m["choices"])
    if m.get("pattern"):
        return m["pattern"][1]
    if f.type in ("bool", bool):
        return "true or false"
    kind = "an integer" if f.type in ("int", int) else "a number"
    lo, hi = m["lo"], m["hi"]
    if lo is not None and hi is not None:
        left, right = "(" if m["lo_open"] else "[", ")" if m["hi_open"] else "]"
        return f"{kind} in {left}{lo:g}, {hi:g}{right}"
    if lo is not None:
        return f"{kind} {'>' if m['lo_open'] else '>='} {lo:g}"
    return kind


def _check(f: dataclasses.Field, v: Any) -> None:
    """Raise RefdopError naming the field when `v` is outside its allowed range."""
    m = f.metadata
    bad = RefdopError(f"{f.name} must be {_describe(f)}, got {v!r}")
    if m["choices"]:
        if v not in m["choices"]:
            raise bad
        return
    if m.get("pattern"):
        if not isinstance(v, str) or not re.fullmatch(m["pattern"][0], v):
            raise bad
        return
    if f.type in ("bool", bool):
        if not isinstance(v, bool):
            raise bad
        return
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise bad
    if f.type in ("int", int) and not isinstance(v, int):
        raise bad
    if isinstance(v, float) and not math.isfinite(v):
        raise bad
    lo, hi = m["lo"], m["hi"]
    if lo is not None and (v <= lo if m["lo_open"] else v < lo):
        raise bad
    if hi is not None and (v >= hi if m["hi_open"] else v > hi):
        raise bad


#: Per-task values the paper states (Sec. 4.2-4.4); everything else is the default.
PRESETS: dict[str, dict[str, Any]] = {
    "nav": dict(iterations=10),
    "fetch": dict(iterations=7),
    # Sec. 4.4 raises alpha from 0.15 to 0.2 for handover; we keep that ratio on our lr.
    "handover": dict(iterations=3, lr=3e-3 * 0.2 / 0.15),
}


def sim_options(task: str, config: Config) -> dict[str, Any]:
    """The simulator's keyword arguments that the config decides: sims.make(task, **these)."""
    opts: dict[str, Any] = {"noise": config.noise}
    if config.obs_size:
        opts["obs_size"] = config.obs_size
    if task == "nav":
        opts["reward"] = config.nav_reward
    return opts


def preset(task: str) -> Config:
    """refdop's configuration for `task` ('nav', 'fetch' or 'handover'): the paper's
    values where it gives them (iterations, handover's larger alpha as a ratio), the
    defaults elsewhere; the departures are PAPER_NOTES.md's "Deviations"."""
    if task not in PRESETS:
        raise RefdopError(f"unknown task {task!r}; choose one of {', '.join(PRESETS)}")
    return Config(**PRESETS[task])


def field_names(cls: type = Config) -> list[str]:
    """The keys of Config, or of another parameters dataclass."""
    return [f.name for f in dataclasses.fields(cls)]


def _parse_value(f: dataclasses.Field, text: str) -> Any:
    """Parse CLI text into the field's type, or raise naming the field and its range."""
    bad = RefdopError(f"{f.name} must be {_describe(f)}, got {text!r}")
    if f.metadata["choices"] or f.metadata.get("pattern"):
        return text
    if f.type in ("bool", bool):
        low = text.strip().lower()
        if low in ("1", "true", "yes", "on"):
            return True
        if low in ("0", "false", "no", "off"):
            return False
        raise bad
    try:
        return int(text) if f.type in ("int", int) else float(text)
    except ValueError:
        raise bad from None


def split_assignment(a: str) -> tuple[str, str]:
    """`key=value` -> (key, value text), or one error line."""
    name, sep, text = a.partition("=")
    name = name.strip()
    if not sep or not name:
        raise RefdopError(f"--set expects key=value, got {a!r}")
    return name, text.strip()


def with_overrides(obj, assignments: list[str]):
    """Apply `key=value` strings (from `--set`) to Config or another parameters dataclass,
    type-checked and validated."""
    fields = {f.name: f for f in dataclasses.fields(obj)}
    changes: dict[str, Any] = {}
    for a in assignments:
        name, text = split_assignment(a)
        if name not in fields:
            raise RefdopError(f"unknown config key {name!r}; known keys: {', '.join(fields)}")
        changes[name] = _parse_value(fields[name], text)
    return dataclasses.replace(obj, **changes)


def from_dict(d: dict[str, Any], cls: type = Config):
    """Rebuild a Config (or another parameters dataclass) from `to_dict` output, validated."""
    known = set(field_names(cls))
    unknown = sorted(set(d) - known)
    if unknown:
        raise RefdopError(f"unknown config key {unknown[0]!r} in stored config")
    return cls(**d)


def to_dict(obj) -> dict[str, Any]:
    return dataclasses.asdict(obj)


def lambda_schedule(config: Config, i: int) -> float:
    """lambda_i for iteration i >= 1 (Sec. 3.2: 'initialized to 0.5 and increases with i').

        lambda_i = min(lambda0 + lambda_step * (i - 1), lambda_max)
    """
    if i < 1:
        raise RefdopError(f"iteration must be an integer >= 1, got {i}")
    return min(config.lambda0 + config.lambda_step * (i - 1), config.lambda_max)


def help_table(cls: type = Config) -> str:
    """Every key of Config (or another parameters dataclass) with its default, range and
    doc, for `--help`."""
    rows = []
    for f in dataclasses.fields(cls):
        rows.append(f"  {f.name:<16} {f.default!s:<10} {f.metadata['doc']} ({_describe(f)})")
    return "\n".join(rows)
