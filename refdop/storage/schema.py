"""The schema of every file refdop reads back, checked field by field before any use.

Each check raises one RefdopError line `<where>: field <name> must be <what>, got <value>`.

results.jsonl, one object a line (refdop.storage.results):

    task        one of nav, fetch, handover
    algo        a name: 1-64 characters of letters, digits, '-', '_', '.'
    seed        an integer in [0, 2**63)
    iteration   an integer in [1, the config's iterations]
    metrics     an object: reward a finite number; success a number in [0, 1];
                states_explored and states_new integers >= 0; dataset an integer >= 0 or
                null; the other counts (COUNTS) integers >= 0 or null; the other success
                rates (RATES) in [0, 1] or null; episode_rewards a list of finite numbers;
                any other metric a finite number, a boolean, null, a string, or a list or
                object of those
    timing      an object of finite numbers >= 0 (seconds), with `total`
    config      an object of strings, finite numbers, booleans and nulls
    version     a string
    digest      64 lowercase hexadecimal digits
    (no other key)

a sweep's identity (manifest.json of `refdop.run`, and each task of a reproduction's):

    task        one of nav, fetch, handover
    config      refdop.config's keys, each in its range (refdop.config.from_dict)
    sim         an object (the simulator's options)
    version     a string

The manifests' frames (format, format_version, digest), units.jsonl and
invocations.jsonl, and the identity a checkpoint carries are described where they are
written (refdop.storage.outdir, refdop.reproduce.store, refdop.experiment.checkpoints).
"""

from __future__ import annotations

import math
import re

from refdop.errors import RefdopError

TASKS = ("nav", "fetch", "handover")
MAX_SEED = 2**63 - 1
NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.\-]{0,63}$")
HEX64 = re.compile(r"^[0-9a-f]{64}$")
MAX_TEXT = 4096
#: metrics that count something: integers >= 0, or null where they do not apply
COUNTS = ("states_explored", "states_new", "dataset", "transitions", "sim_calls",
          "nodes_expanded", "states_generated", "states_generated_new", "updates")
#: metrics that are fractions of episodes: numbers in [0, 1], or null
RATES = ("success", "policy_success", "planner_success")
REQUIRED_METRICS = ("reward", "success", "states_explored", "states_new", "dataset")
LINE_KEYS = ("task", "algo", "seed", "iteration", "metrics", "timing", "config", "version",
             "digest")


def short(v, n: int = 60) -> str:
    text = repr(v)
    return text if len(text) <= n else text[: n - 5] + " ...)"


def bad(where: str, field: str, what: str, v) -> RefdopError:
    return RefdopError(f"{where}: field {field} must be {what}, got {short(v)}")


def is_int(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def is_number(v) -> bool:
    return (isinstance(v, (int, float)) and not isinstance(v, bool)
            and math.isfinite(v))


def need(d: dict, key: str, where: str, field: str | None = None):
    if key not in d:
        raise RefdopError(f"{where}: field {field or key} is missing")
    return d[key]


def obj(v, where: str, field: str) -> dict:
    if not isinstance(v, dict):
        raise bad(where, field, "an object", v)
    return v


def text(v, where: str, field: str, pattern: re.Pattern | None = None,
         what: str = "a string") -> str:
    if not isinstance(v, str) or len(v) > MAX_TEXT or (pattern is not None
                                                        and not pattern.match(v)):
        raise bad(where, field, what, v)
    return v


def integer(v, where: str, field: str, lo: int = 0, hi: int = MAX_SEED) -> int:
    if not is_int(v) or not lo <= v <= hi:
        raise bad(where, field, f"an integer in [{lo}, {hi}]", v)
    return v


def number(v, where: str, field: str, lo: float = -math.inf, hi: float = math.inf) -> float:
    if not is_number(v) or not lo <= v <= hi:
        rng = "a finite number" if lo == -math.inf and hi == math.inf else \
            f"a number in [{lo:g}, {hi:g}]"
        raise bad(where, field, rng, v)
    return v


def choice(v, where: str, field: str, choices) -> str:
    if v not in choices or not isinstance(v, str):
        raise bad(where, field, "one of " + ", ".join(choices), v)
    return v


def plain(v, where: str, field: str) -> None:
    """A JSON scalar, or a list or object of them (nesting is bounded by the parser)."""
    if v is None or isinstance(v, (bool, str)) or is_number(v):
        return
    if isinstance(v, list):
        for k, x in enumerate(v):
            plain(x, where, f"{field}[{k}]")
        return
    if isinstance(v, dict):
        for k, x in v.items():
            plain(x, where, f"{field}.{k}")
        return
    raise bad(where, field, "a JSON value", v)


def only(d: dict, keys, where: str, what: str) -> None:
    extra = sorted(set(d) - set(keys))
    if extra:
        raise RefdopError(f"{where}: {what} has an unknown field {extra[0]!r}")


def metric(name: str, v, where: str) -> None:
    field = f"metrics.{name}"
    if name in COUNTS:
        if v is not None or name in ("states_explored", "states_new"):
            integer(v, where, field)
    elif name in RATES:
        if v is not None or name == "success":
            number(v, where, field, 0.0, 1.0)
    elif name == "reward":
        number(v, where, field)
    elif name == "episode_rewards":
        if not isinstance(v, list):
            raise bad(where, field, "a list of finite numbers", v)
        for k, x in enumerate(v):
            number(x, where, f"{field}[{k}]")
    else:
        plain(v, where, field)


def results_line(row, where: str, iterations: int | None = None) -> dict:
    """Check one parsed results line (the module docstring); returns it."""
    if not isinstance(row, dict):
        raise RefdopError(f"{where}: a results line must be a JSON object, got "
                          f"{type(row).__name__}")
    for k in LINE_KEYS:
        need(row, k, where)
    only(row, LINE_KEYS, where, "the results line")
    choice(row["task"], where, "task", TASKS)
    text(row["algo"], where, "algo", NAME, "an algorithm name")
    integer(row["seed"], where, "seed")
    if not is_int(row["iteration"]) or row["iteration"] < 1 or (
            iterations is not None and row["iteration"] > iterations):
        top = f"{iterations}]" if iterations is not None else "...]"
        raise RefdopError(f"{where}: field iteration must be in [1, {top}, got "
                          f"{short(row['iteration'])}")
    metrics = obj(row["metrics"], where, "metrics")
    for k in REQUIRED_METRICS:
        if k not in metrics:
            raise RefdopError(f"{where}: results line lacks the metric {k!r}")
    for k, v in metrics.items():
        metric(k, v, where)
    timing = obj(row["timing"], where, "timing")
    need(timing, "total", where, "timing.total")
    for k, v in timing.items():
        number(v, where, f"timing.{k}", 0.0)
    config = obj(row["config"], where, "config")
    for k, v in config.items():
        if not (v is None or isinstance(v, (bool, str)) or is_number(v)):
            raise bad(where, f"config.{k}", "a string, number, boolean or null", v)
    text(row["version"], where, "version")
    text(row["digest"], where, "digest", HEX64, "64 lowercase hexadecimal digits")
    return row


def sweep_identity(ident, where: str, field: str = "") -> dict:
    """Check a sweep's identity (task, config, sim, version; module docstring)."""
    from refdop import config as cfg

    pre = f"{field}." if field else ""
    ident = obj(ident, where, field or "manifest")
    choice(need(ident, "task", where, pre + "task"), where, pre + "task", TASKS)
    config = obj(need(ident, "config", where, pre + "config"), where, pre + "config")
    try:
        cfg.from_dict(config)
    except (RefdopError, TypeError) as e:
        raise RefdopError(f"{where}: field {pre}config: {' '.join(str(e).split())}") from None
    obj(need(ident, "sim", where, pre + "sim"), where, pre + "sim")
    text(need(ident, "version", where, pre + "version"), where, pre + "version")
    return ident
