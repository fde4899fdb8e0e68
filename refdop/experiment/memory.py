"""How much memory a run needs, estimated before it starts; a refusal when it will not fit.

    est = estimate(config, sim, algo="dop", runs=1, processes=0)
    est.total      bytes: the interpreter and libraries (BASE), plus `runs` runs at their
                   peak, plus BASE for each of `processes` worker processes
    check(est)     RefdopError, one line naming the estimate and the key to lower, when
                   est.variable (what the runs and workers add) exceeds available_bytes();
                   a passed estimate is remembered (`vouched`), so that a run checks its
                   memory once, where its sweep decided how many runs to hold at once

The estimate bounds the peak resident memory of one run from above, as the sum of
its parts, in bytes (A = actions, obs = C*H*W of one image, S = bytes of one state,
N = transitions(config) = T * descents * H * iterations, times 1 + M * rollout_cap
when dataset_rollouts; obs from config.obs_size when it is set, else from the
simulator; each part is one function below):

    dataset      D^{0:I}: N * (2 obs + 2 S + 17), up to twice that while it doubles
    network      the Q-network: its parameters in PARAM_COPIES = 6 copies (live; Adam's
                 m and v; the gradients; pi^{i-1} and the next pi^i while both are
                 alive), and the kernels' buffers (nn/kernel.py) for the rows they see: a
                 training batch, and up to INFER_CHUNK rows of inference each for the TD
                 targets and the policy
    evaluation   one greedy step of all eval_episodes episodes: their states, keys and
                 rewards; with a Q-network, the images and Q rows of their distinct states
    Q cache      the Q rows two QPolicy objects cache, at most QPolicy.MAX_CACHED each
    tree         the search tree at capacity (tree.py: every array filled when it is
                 allocated) for min(state space, 1 + T I descents H (A + 1)) nodes, and the
                 two explored-state sets
    planner      the planner evaluation (eval_planner): its uniforms, Q table and the
                 images of the states it plans through

(dataset, network and Q cache for algorithms with a Q-network only: those whose
registry class saves checkpoints). The state space is the simulator's `n_states`
when it has one, else the key space of the tasks in sims/, else unbounded. Runs held
at once (`runs`: the seeds a sweep steps in lockstep) multiply everything but BASE,
the interpreter with NumPy, Numba's kernels, Pillow and matplotlib loaded, measured
at about 200 MB. benchmarks/bench_memory.py prints the estimate against the measured
peak RSS; tests/test_faults_memory.py holds them within a factor of 2.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field, replace

from refdop.errors import RefdopError

BASE = 200 * 2**20  # bytes: python + numpy + numba (kernels loaded) + pillow + matplotlib
KEY_BYTES = 100     # one int in a Python set, with its share of the hash table
ROW_BYTES = 200     # a cached Q row: ndarray view and two dict entries, besides 8 A
EPISODE_BYTES = 350  # an evaluation episode, besides its states: keys, actions, rewards, JSON
MISS_BUFFER = 4096  # refdop.search.search's: Q rows computed at once
TREE_CAPACITY = 4096  # refdop.search.Search's first capacity, doubled when full
DATASET_CAPACITY = 256  # refdop.agent.dataset.Dataset's
PARAM_COPIES = 6
#: integer keys tried, in this order, when looking for the one to lower
KEYS = ("T", "descents", "iterations", "H", "eval_episodes", "conv_filters", "hidden",
        "batch_size", "M", "rollout_cap", "eval_descents", "eval_horizon", "obs_size")
#: estimates that passed `check` in this process, by (config, algo, simulator signature)
_VOUCHED: set = set()


def fmt(n: float) -> str:
    """Bytes for people: 1.5 GB, 312 MB, 40 kB."""
    for unit, size in (("TB", 2**40), ("GB", 2**30), ("MB", 2**20), ("kB", 2**10)):
        if n >= size:
            return f"{n / size:.3g} {unit}"
    return f"{int(n)} B"


def fmt_seconds(s: float) -> str:
    """Seconds for people: 3.2 years, 12 days, 5.1 hours, 40 min, 12 s."""
    for unit, size in (("years", 365 * 86400), ("days", 86400), ("hours", 3600),
                       ("min", 60)):
        if s >= 2 * size:
            return f"{s / size:.3g} {unit}"
    return f"{s:.3g} s"


@dataclass(frozen=True)
class Estimate:
    """The estimate of `estimate()`: bytes per part of one run, `runs` runs, and `base`."""

    parts: dict[str, int]
    runs: int = 1
    base: int = BASE
    config: object = field(default=None, repr=False, compare=False)
    shape: tuple = field(default=(), repr=False, compare=False)
    #: worker processes that hold the runs, each with its own interpreter (BASE)
    processes: int = 0

    @property
    def per_run(self) -> int:
        return sum(self.parts.values())

    @property
    def variable(self) -> int:
        """What the runs and their worker processes add: runs * per_run + processes * base."""
        return self.runs * self.per_run + self.processes * self.base

    @property
    def total(self) -> int:
        return self.base + self.variable

    def describe(self) -> str:
        """The parts, largest first: '2 runs at once x 1.2 GB: dataset 1.1 GB, ...'."""
        big = sorted(self.parts.items(), key=lambda kv: -kv[1])
        parts = ", ".join(f"{k} {fmt(v)}" for k, v in big if v >= 2**20) or "all below 1 MB"
        workers = f" in {self.processes} worker processes" if self.processes else ""
        return f"{self.runs} runs at once{workers} x {fmt(self.per_run)}: {parts}" \
            if self.runs > 1 else parts


def state_space(sim) -> int | None:
    """How many distinct state keys `sim` can produce: its `n_states` (None: too many to
    matter)."""
    n = getattr(sim, "n_states", None)
    return n if isinstance(n, int) and not isinstance(n, bool) and n > 0 else None


def _grown(n: int, first: int) -> tuple[int, int]:
    """(capacity holding n, capacity before it) of an array that doubles from `first`."""
    cap, before = first, 0
    while cap < n:
        before, cap = cap, cap * 2
    return cap, before


def transitions(c) -> int:
    """N, the transitions D^{0:I} holds at the end: H per descent, `descents` per search
    call, T calls per iteration (fewer at terminal states), and the roll-outs' too when
    dataset_rollouts."""
    n = c.T * c.descents * c.H * c.iterations
    return n + n * c.M * c.rollout_cap if c.dataset_rollouts else n


def dataset_bytes(c, obs: int, S: int) -> int:
    """D^{0:I}: b = 2 obs + 2 S + 17 bytes a transition; while the arrays double, the
    old ones (full) and the new ones (holding a copy) are both resident."""
    n = transitions(c)
    _, before = _grown(n, DATASET_CAPACITY)
    return (2 * obs + 2 * S + 17) * max(n, 2 * before)


def network_bytes(c, obs_shape: tuple[int, int, int], A: int) -> int:
    """Q_theta: PARAM_COPIES copies of the parameters, and KernelNet's buffers for the
    rows they see (a training batch; the TD targets' and the policies' inference): per
    row the padded input, the pooled map and its int8 argmax, the hidden layer and Q, and
    in training dL/d of the pooled map, the hidden layer and Q besides."""
    from refdop.nn.qnet import INFER_CHUNK, KERNEL, PAD, default_conv_stride, param_shapes

    dt, F = 4, c.conv_filters
    stride = default_conv_stride(obs_shape)
    params = sum(math.prod(s) for s in param_shapes(obs_shape, A, F, c.hidden,
                                                    stride).values())
    C, H, W = obs_shape
    nP = ((H + 2 * PAD - KERNEL) // stride + 1) // 2 * (((W + 2 * PAD - KERNEL) // stride
                                                          + 1) // 2)
    padded = C * (H + 2 * PAD + stride) * (W + 2 * PAD)
    infer = dt * (padded + F * nP + c.hidden + A) + F * nP  # bytes a row
    train = dt * (padded + 2 * F * nP + 2 * c.hidden + 2 * A) + F * nP
    batch = min(c.batch_size, max(transitions(c), 1))
    rows_live = min(INFER_CHUNK, max(batch, c.M))  # TD targets and the search's Q rows
    rows_policy = min(INFER_CHUNK, max(c.eval_episodes, c.M))  # evaluation and roll-outs
    return PARAM_COPIES * dt * params + train * batch + infer * (rows_live + rows_policy)


def evaluation_bytes(c, obs: int, S: int, A: int, space: float, learns: bool) -> int:
    """One greedy step of all eval_episodes at once: 4 copies of their states and
    EPISODE_BYTES each; for a Q-network, the images (uint8 and float32) and Q rows
    (float32 and float64) of the distinct states among them."""
    E = c.eval_episodes
    return E * (4 * S + EPISODE_BYTES) + (int(min(E, space)) * (5 * obs + 12 * A) if learns
                                          else 0)


def q_cache_bytes(c, A: int, space: float) -> int:
    """The Q rows two QPolicy objects cache: the states one iteration's searches,
    roll-outs and greedy evaluation ask about, at most QPolicy.MAX_CACHED each (the
    planner's rows are its own table's, planner_bytes)."""
    from refdop.agent.policy import QPolicy

    seen = c.T * c.descents * c.H * (1 + c.M * c.rollout_cap) + c.eval_episodes * c.eval_horizon
    return int(2 * min(QPolicy.MAX_CACHED, seen, space) * (8 * A + ROW_BYTES))


def tree_bytes(c, sim, rule: str, space: float) -> int:
    """The search tree at capacity (every array is filled when allocated; old and new
    while it doubles), for at most min(state space, 1 + T I descents H (cand + 1))
    nodes, cand = 1 for the 'one-random' candidate rule, else A; and the explored-state
    sets."""
    from refdop.search import tree as T

    A = sim.n_actions
    probe = T.Tree(A, sim.state_shape[0], 64)
    per_node = sum(v.nbytes for v in vars(probe).values() if hasattr(v, "nbytes")) / 64
    cand = 1 if rule == "one-random" else A
    calls = c.T * c.iterations * c.descents * c.H
    cap, before = _grown(int(min(1 + calls * (cand + 1), space)), TREE_CAPACITY)
    generated = min(space, calls * (A + 1 + c.M * c.rollout_cap))
    return int(per_node * (cap + before) + 2 * KEY_BYTES * generated)


def planned_states(c, A: int) -> int:
    """States one planner evaluation may reach (0 when eval_planner is off): every decision
    (eval_episodes * eval_horizon) runs eval_descents descents of H steps, each expanding
    up to A actions and rolling out M * rollout_cap steps."""
    if not getattr(c, "eval_planner", False):
        return 0
    per_decision = c.eval_descents * c.H * (A + 1 + c.M * c.rollout_cap)
    return c.eval_episodes * c.eval_horizon * per_decision


def planner_bytes(c, obs: int, A: int, space: float, learns: bool,
                  cache_images: bool) -> int:
    """The planner evaluation (config.eval_planner): one act call's uniforms (eval_episodes
    decisions x eval_descents x H rows of refdop.search.kernel.row_width), its Q table,
    and, with a Q-network, the images its Q rows need, which are kept for the run (up to
    CachedObserver.MAX_CACHED; none when the simulator's `cache_images` is False), with
    one batch of MISS_BUFFER images at a time."""
    if not planned_states(c, A):
        return 0
    row = 5 + 2 * A + 5 * c.M * c.rollout_cap  # refdop.search.kernel.row_width
    uniforms = 8 * c.eval_episodes * c.eval_descents * c.H * row
    states = min(planned_states(c, A), space)
    total = uniforms + int(states * (8 * A + 16))
    if learns:
        try:
            from refdop.agent.policy import CachedObserver
            kept = CachedObserver.MAX_CACHED if cache_images else 0
        except ImportError:
            kept = 0
        seen = min(states * c.iterations, space)
        total += int(min(kept, seen) * (obs + KEY_BYTES) + min(MISS_BUFFER, seen) * 5 * obs)
    return total


def obs_shape(config, sim) -> tuple[int, int, int]:
    """The observation shape of `sim` built with `config`: config.obs_size decides the side
    when it is set (square images), so that halving it shows in the estimate."""
    C, H, W = sim.obs_shape
    side = getattr(config, "obs_size", 0)
    return (C, side, side) if side and (side, side) != (H, W) else (C, H, W)


def signature(sim) -> tuple:
    """What the estimate reads of a simulator: its class, action and state spaces, shapes."""
    return (f"{type(sim).__module__}:{type(sim).__qualname__}", int(sim.n_actions),
            tuple(sim.obs_shape), tuple(sim.state_shape), str(sim.state_dtype),
            state_space(sim))


def vouched(config, sim, algo: str) -> bool:
    """Whether an estimate of (config, sim, algo) passed `check` in this process already."""
    return (config, algo, signature(sim)) in _VOUCHED


def vouch(config, sim, algo: str) -> None:
    """Record that (config, sim, algo) fits, as decided elsewhere (a worker's client)."""
    _VOUCHED.add((config, algo, signature(sim)))


def estimate(config, sim, algo: str = "dop", runs: int = 1, learns: bool | None = None,
             processes: int = 0) -> Estimate:
    """The peak memory of `runs` runs of `algo` on `sim` with `config` (module docstring),
    held by `processes` worker processes (0: in this one).

    learns: whether the algorithm has a Q-network and a dataset; by default, what its
    registry entry says (DOP does, the UCT baselines do not). The parts counted are the
    ones its registry entry lists (AlgoSpec.memory); all of them for an unknown name.
    """
    from refdop import algorithms

    spec = algorithms.REGISTRY.get(algo)
    if learns is None:
        learns = bool(spec.learns) if spec is not None else True
    wanted = set(spec.memory) if spec is not None else set(algorithms.MEMORY_PARTS)
    c, A = config, sim.n_actions
    shape = obs_shape(config, sim)
    obs = math.prod(shape)
    S = math.prod(sim.state_shape) * sim.state_dtype.itemsize
    space = state_space(sim) or float("inf")
    parts = {"tree": tree_bytes(c, sim, spec.rule if spec is not None else "", space),
             "evaluation": evaluation_bytes(c, obs, S, A, space, learns),
             "planner": planner_bytes(c, obs, A, space, learns, sim.cache_images)}
    if learns:
        parts["dataset"] = dataset_bytes(c, obs, S)
        parts["network"] = network_bytes(c, shape, A)
        parts["Q cache"] = q_cache_bytes(c, A, space)
    parts = {k: v for k, v in parts.items() if k in wanted}
    return Estimate({k: int(v) for k, v in parts.items()}, runs=runs, config=config,
                    shape=(sim, algo, learns), processes=processes)


def key_to_lower(est: Estimate) -> str:
    """The config key to lower: among the keys whose halving shrinks the estimate by at
    least a quarter as much as the best one does, the one furthest above its default
    (T and descents both scale the dataset; the one that was raised is at fault)."""
    from refdop.config import Config

    sim, algo, learns = est.shape
    scored = []
    for k in KEYS:
        v = getattr(est.config, k)
        if v < 2:
            continue
        smaller = estimate(replace(est.config, **{k: v // 2}), sim, algo, est.runs, learns,
                           est.processes)
        default = getattr(Config, k) or native_obs_size(sim)
        scored.append((est.variable - smaller.variable, v / default, k))
    if not scored:
        return KEYS[0]
    most = max(g for g, _, _ in scored)
    return max((r, -KEYS.index(k), k) for g, r, k in scored if g >= 0.25 * most)[2]


def native_obs_size(sim) -> int:
    """The side of `sim`'s images when obs_size is not given (its class's default)."""
    import inspect

    p = inspect.signature(type(sim).__init__).parameters.get("obs_size")
    d = p.default if p is not None else None
    return d if isinstance(d, int) and d > 0 else int(sim.obs_shape[-1])


def _proc_bytes(path: str, key: str) -> int | None:
    """The `key: N kB` field of a /proc file in bytes, or None where there is none."""
    try:
        with open(path, encoding="ascii") as fh:
            for line in fh:
                if line.startswith(key + ":"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return None


def _meminfo(key: str) -> int | None:
    return _proc_bytes("/proc/meminfo", key)


def _status(key: str) -> int | None:
    return _proc_bytes("/proc/self/status", key)


def peak_rss() -> int | None:
    """This process's peak resident memory (VmHWM), in bytes; None where unknown.

    (Not getrusage's ru_maxrss: on Linux a child starts with its parent's peak, which
    survives the exec.)"""
    return _status("VmHWM")


def _cgroup_room() -> int | None:
    """memory.max - memory.current of this process's cgroup (v2), if it has a limit."""
    try:
        with open("/proc/self/cgroup", encoding="ascii") as fh:
            path = next((ln.strip().split(":", 2)[2] for ln in fh if ln.startswith("0::")), None)
        if path is None:
            return None
        base = os.path.join("/sys/fs/cgroup", path.lstrip("/"))
        with open(os.path.join(base, "memory.max"), encoding="ascii") as fh:
            limit = fh.read().strip()
        if limit == "max":
            return None
        with open(os.path.join(base, "memory.current"), encoding="ascii") as fh:
            return int(limit) - int(fh.read().strip())
    except (OSError, ValueError, IndexError):
        return None


def available_bytes() -> int | None:
    """Memory this process may still take: the least of the free memory (MemAvailable),
    its cgroup's room and its address-space limit's room (ulimit -v); None if unknown."""
    room = [r for r in (_meminfo("MemAvailable"), _cgroup_room()) if r is not None]
    try:
        import resource
        soft, _ = resource.getrlimit(resource.RLIMIT_AS)
        vm = _status("VmSize")
        if soft != resource.RLIM_INFINITY and vm is not None:
            room.append(soft - vm)
    except (ImportError, OSError, ValueError):
        pass
    return max(0, min(room)) if room else None


def check(est: Estimate, available: int | None = None, what: str = "this run") -> Estimate:
    """Refuse, in one line naming the estimate and the key to lower, an estimate that
    does not fit in `available` bytes (default: available_bytes())."""
    if available is None:
        available = available_bytes()
    if available is None or est.variable <= available:
        if est.config is not None and est.shape:
            _VOUCHED.add((est.config, est.shape[1], signature(est.shape[0])))
        return est
    key = key_to_lower(est)
    raise RefdopError(f"{what} needs about {fmt(est.variable)} of memory ({est.describe()}), "
                      f"more than the {fmt(available)} available; lower {key} (now "
                      f"{getattr(est.config, key)})")
