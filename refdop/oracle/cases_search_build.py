"""Building the oracle's search cases (refdop.oracle.cases_search solves them).

Each case is built for one convention of docs/spec/search.md: its params, roots and
uniforms, and a stand-in Q (`nav_q`), tabled at the rows the search reads. Inputs are
machine-independent: roots from Delta's draws, U from Generator.random (a few entries
set to exact constants), Q rows from integer arithmetic and one IEEE division, the
planner's policy tree from random-UCT searches (one candidate per visit: no Eq. 3
choice, so no libm), fetch's pose table as in sim.fetch.*; REQUIRE draws the uniforms
again until a case shows what it names, so that the planted bug of docs/oracle.md's table
cannot pass it.
"""

from __future__ import annotations

import numpy as np

import sims
from refdop.oracle.cases_search import CAPACITY, Uniforms, search_params, solve, tolerances
from refdop.oracle.suite import Case, OracleError
from refdop.search import Search
from refdop.search import kernel as K
from refdop.search.admissible import admissible_mask
from refdop.search.tree import root_action

GOAL = (15, 12, 3)  # nav's default targets: every state carries them
NAV_KEYS = sims.make("nav").keys
NEAR = (14, 12, 3, *GOAL)  # robot 0 one square left of its target: a = 3 ends the episode
N_ACTIONS = {"nav": 125, "fetch": 10}


def nav_q(kind: str):
    """A stand-in for Q_theta on nav, a fixed function of the state (exact float64
    operations only, so the tables are the same bits everywhere):

        sparse  a few actions per state (the `hi` ones) in [1, 1.875] (8 levels: ties
                occur), the others in [0, 0.5): with lambda >= 0.6 Eq. 2 admits the hi
                actions only (small trees)
        flat    as sparse, every hi action exactly 1.0 (Eq. 3's ties by u)
        noop    as sparse, with Q(s, noop) = 2: the search executes the noop first
        goal    1 - D(s'_a) / 18 of the noise-free successor s'_a, plus a jitter below
                2^-7 (< 1/18): greedy in it walks to the goal
    """
    free = sims.make("nav", noise=0.0)
    a = np.arange(free.n_actions)

    def fn(states):
        states = np.asarray(states, np.int64)
        k = free.keys(states)[:, None]
        jitter = ((k * 31 + a * 17) % 97) / 97.0
        if kind == "goal":
            nxt, r, _ = free.step_batch_uniforms(np.repeat(states, len(a), 0),
                                                 np.tile(a, len(states)),
                                                 np.full((len(states) * len(a), 2), 0.99))
            return r.reshape(len(states), len(a)) + jitter * 2.0 ** -7
        hi = ((k * 7 + a * 11) % 53 < 2) | (a == (k * 13) % 125)
        level = np.ones_like(jitter) if kind == "flat" else 1.0 + ((k * 5 + a * 3) % 8) / 8.0
        q = np.where(hi, level, jitter * 0.5)
        if kind == "noop":
            q[:, 0] = 2.0
        return q

    return fn


def _executed_steps(out: dict, p: dict, k: int):
    """(d, h, row) of call k's executed transitions, in order."""
    d, h = 0, 1
    for row in np.flatnonzero(out["executed.call"] == k).tolist():
        yield d, h, row
        if out["executed.terminals"][row] or h == p["H"]:
            d, h = d + 1, 1
        else:
            h += 1


def rows_read(out: dict, inputs: dict, p: dict, A: int) -> tuple[set, set]:
    """The state keys whose Q rows a 'calls' case reads (Eq. 2's at every searched state;
    the roll-outs' at every step that does not explore), from its outputs."""
    keys = NAV_KEYS
    q_rows = set(keys(out["executed.states"]).tolist()) if p["rule"] == "admissible" else set()
    qr_rows, row, off = set(), 0, 5 + 2 * A
    for k in range(len(inputs["roots"])):
        for d, h, e in _executed_steps(out, p, k):
            if out["executed.terminals"][e]:
                continue
            for m in range(p["M"]):
                for j in range(p["rollout_cap"]):
                    u = inputs["U"][k, d, h - 1, off + 5 * (m * p["rollout_cap"] + j)]
                    if p["rollout"] == "q" and not u < p["rollout_eps"]:
                        qr_rows.add(int(keys(out["rollouts.states"][row][None])[0]))
                    row += 1
                    if out["rollouts.terminals"][row - 1]:
                        break
    return q_rows, qr_rows


BASE = {"task": "nav", "noise": 0.05, "mode": "calls", "rule": "admissible", "rollout": "random",
        "root": "mean", "H": 2, "M": 2, "C": 0.7, "gamma": 0.8, "lam": 0.6, "eps_A": 0.3,
        "eps_mode": "probability", "rollout_cap": 4, "rollout_eps": 0.25, "descents": 2,
        "terminal": "absorbing"}


def uniforms(rng, p: dict, K_: int) -> np.ndarray:
    """U [K, D, H, row_width] for K calls of params p."""
    A = N_ACTIONS[p["task"]]
    return rng.random((K_, p["descents"], p["H"], K.row_width(A, p["M"], p["rollout_cap"])))


class _Memo:
    """A Q function (nav_q) that keeps every row it computed, by key."""

    def __init__(self, fn):
        self.fn, self.rows = fn, {}

    def __call__(self, states):
        out = self.fn(states)
        self.rows.update(zip(NAV_KEYS(states).tolist(), out, strict=True))
        return out

    def table(self, keys) -> tuple[np.ndarray, np.ndarray]:
        keys = np.array(sorted(keys), np.int64)
        return keys, np.array([self.rows[k] for k in keys.tolist()]).reshape(len(keys), 125)


def rows_of(inputs: dict, p: dict, fns: dict) -> dict[str, set]:
    """The keys of the rows a case's search reads, per table, from runs on function-backed
    tables. A planner decision reads what a training call from its root on an empty tree
    reads (tests/test_oracle_search.py checks it)."""
    if p["mode"] == "planner" and "policy.keys" in inputs and "q" in fns:
        raise AssertionError("a planner case with a policy tree reads no Q")
    parts = [{**inputs, "roots": inputs["roots"][k:k + 1], "U": inputs["U"][k:k + 1]}
             for k in range(len(inputs["roots"]))] if p["mode"] == "planner" else [inputs]
    calls, keys = {**p, "mode": "calls"}, {n: set() for n in fns}
    for x in parts:
        q_rows, qr_rows = rows_read(solve(x, calls, fns=fns)[0], x, calls, 125)
        keys.setdefault("q", set()).update(q_rows)
        keys["qr" if "qr" in fns else "q"].update(qr_rows)
    return keys


def search_case(name: str, doc: str, p: dict, roots, U, q: str | None = "sparse",
                qr: str | None = None, preload: bool = True, extra: dict | None = None) -> Case:
    """A case whose tables hold the rows its search reads: all present before the first
    call (preload), or none (the caller fills them). A training case without preload
    holds every row the kernel asks for (stopped steps ask for rows of zero-row plans).
    extra: more inputs (the planner's policy tree, fetch's pose table)."""
    inputs = {"roots": np.array(roots, np.int64).reshape(len(roots), -1), "U": U,
              **(extra or {})}
    fns = {k: _Memo(nav_q(v)) for k, v in (("q", q), ("qr", qr)) if v is not None}
    keys = rows_of(inputs, p, fns) if fns else {}
    if p["mode"] == "calls" and not preload:
        keys = {n: set(fn.rows) for n, fn in fns.items()}  # all it asked for (one run)
    for n, fn in fns.items():
        k, v = fn.table(keys[n])
        inputs.update({f"{n}.keys": k, f"{n}.values": v,
                       f"{n}.preloaded": np.full(len(k), preload)})
    tol, optional, platform = tolerances(solve(inputs, p)[0])
    return Case(f"search.{name}", "search", doc, p, inputs, tolerances=tol, optional=optional,
                platform=platform)


#: Eq. 2 keeping the actions within 1% of the best (offset reading): on the goal Q, the
#: moves that bring the most robots closer
GREEDY = {"eps_mode": "offset", "lam": 0.99, "eps_A": 0.0}


def _with(p: dict, **kw) -> dict:
    return {**BASE, **p, **kw}


def _set(U, index, value) -> np.ndarray:
    U = U.copy()
    U[index] = value
    return U


def _policy(rng) -> dict:
    """A random-UCT training tree (its visited nodes) as the planner's policy.* input."""
    nav, p = sims.make("nav"), _with({}, rule="one-random", rollout="tree", H=3, descents=3)
    roots = [nav.reset(rng) for _ in range(3)]
    search = Search(nav, "one-random", search_params(p), capacity=CAPACITY)
    for r in roots:
        search.run(r, 0.5, Uniforms(uniforms(rng, p, 1)[0]), rollout="tree")
    a = search.tree.arrays()
    seen = a["eta"].sum(1) > 0
    return {"policy.keys": a["node_key"][seen], "policy.eta": a["eta"][seen],
            "policy.value_sum": a["edge_value_sum"][seen]}


def _steps(c: Case):
    """The kernel's trace rows (Trace fields at one step) of every committed step."""
    for k, r in enumerate(solve(c.inputs, c.params)[1]["results"]):
        for d, h in zip(*np.nonzero(r.trace.node >= 0), strict=True):
            yield k, d, h + 1, {f: getattr(r.trace, f)[d, h] for f in r.trace._fields}


def _offset_matters(c: Case) -> bool:
    """Some step's set differs from the one without eps_A."""
    return any(not np.array_equal(t["mask"], admissible_mask(t["value"], c.params["lam"], 0.0,
                                                             "offset")) for *_, t in _steps(c))


def _rules_differ(c: Case, other: int = 1) -> bool:
    """Some decision's root action by visits (other = 1; by reward: 2) differs from the
    one by mean."""
    for k in range(len(c.inputs["roots"])):
        one = {**c.inputs, "roots": c.inputs["roots"][k:k + 1], "U": c.inputs["U"][k:k + 1]}
        out = solve(one, c.params)[0]
        eta, vsum = out["tree.eta"][0], out["tree.edge_value_sum"][0]
        child, reward = out["tree.child"][0], out["tree.edge_reward"][0]
        if root_action(eta, vsum, child, reward, 0) != root_action(eta, vsum, child, reward,
                                                                   other):
            return True
    return False


def _equal_eps_matters(c: Case) -> bool:
    """A roll-out step at u == eps whose explored action is not the greedy one."""
    out, p, u = solve(c.inputs, c.params)[0], c.params, c.inputs["U"][0, 0, 0]
    n = p["M"] * p["rollout_cap"]
    first = u[5 + 2 * 125::5][:n]
    acts = out["rollouts.actions"][:n]
    return any(e == p["rollout_eps"] and min(int(x * 125), 124) != a for e, x, a in zip(
        first, u[6 + 2 * 125::5][:n], acts, strict=False))


def _shared_table_matters(c: Case) -> bool:
    """Without a qr table, the roll-outs' misses go to q's table, labelled 0, and only
    keys not present after the table-0 batch: a qr table of its own (a copy of q's,
    filled apart) gives other fills."""
    out = solve(c.inputs, c.params)[0]
    twin = {**c.inputs, **{f"qr.{f}": c.inputs[f"q.{f}"] for f in ("keys", "values",
                                                                   "preloaded")}}
    try:
        other = solve(twin, c.params)[0]
    except OracleError:  # the twin asks for rows the case's table has not: other fills
        return True
    return bool((other["fills.table"] == 1).any()) and not all(
        np.array_equal(out[f], other[f]) for f in ("fills.keys", "fills.batch"))


def _unsorted_batch(c: Case) -> bool:
    out = solve(c.inputs, c.params)[0]
    return any(np.any(np.diff(out["fills.keys"][out["fills.batch"] == b]) < 0)
               for b in np.unique(out["fills.batch"]))


def _calls_of(c: Case) -> list[Case]:
    """A planner case's decisions as one-call training cases (with every row present),
    which compute the same decisions; a training case itself."""
    if c.params["mode"] == "calls":
        return [c]
    x = {**c.inputs, **{f"{t}.preloaded": np.ones_like(c.inputs[f"{t}.preloaded"])
                        for t in ("q", "qr") if f"{t}.keys" in c.inputs}}
    return [Case(c.name, c.kind, c.doc, {**c.params, "mode": "calls"},
                 {**x, "roots": x["roots"][k:k + 1], "U": x["U"][k:k + 1]})
            for k in range(len(x["roots"]))]


def robust(c: Case) -> bool:
    """Every Eq. 3 choice survives a last bit of libm's ln: a finite best score beats every
    other by more than 1e-9 relative, or ties it exactly with equal counts (equal bits
    whatever ln returns). A planner case with a policy tree reads none (one candidate)."""
    if "policy.keys" in c.inputs:
        return c.params["rule"] == "one-random"
    return all(robust_choice(t["scores"], t["eta"]) for one in _calls_of(c)
               for *_, t in _steps(one))


def robust_choice(scores: np.ndarray, eta: np.ndarray) -> bool:
    """One choice of `robust`: scores [A] (Eq. 3) and the counts eta [A] it saw."""
    best = scores.max()
    if np.isinf(best):  # unvisited candidates: decided by Q and u, no ln
        return True
    near = np.abs(scores - best) <= 1e-9 * max(1.0, abs(best))
    return bool(np.all(scores[near] == best) and len(set(eta[near].tolist())) == 1)


#: case -> what its inputs must show, or a planted bug could pass it (build draws again)
REQUIRE = {
    "dop.offset": _offset_matters,
    "terminal_mask": lambda c: bool(solve(c.inputs, c.params)[0]["rollouts.terminals"].any()),
    "rollout_eps": _equal_eps_matters,
    "fill_rows": _unsorted_batch,
    "planner.uct": _rules_differ,
    "planner.root_reward": lambda c: _rules_differ(c, 2),
    "fill_shared": _shared_table_matters,
    "fetch_terminal": lambda c: bool(solve(c.inputs, c.params)[0]["executed.terminals"].any()),
}


def build(rng: np.random.Generator) -> list[Case]:
    nav = sims.make("nav")
    r = [nav.reset(rng).tolist() for _ in range(6)]
    goal, near, two = [*GOAL, *GOAL], list(NEAR), [13, 12, 3, *GOAL]
    corner = [0, 3, 12, *GOAL]
    b = BASE
    off = 5 + 2 * 125  # the roll-outs' uniforms start here
    cases = []

    def add(name, doc, p, roots, U=None, **kw):
        p = _with(p)
        for _ in range(100):  # uniforms until the case is robust and shows what it names
            u = uniforms(rng, p, len(roots)) if U is None else U(p) if callable(U) else U
            c = search_case(name, doc, p, roots, u, **kw)
            if robust(c) and (name not in REQUIRE or REQUIRE[name](c)):
                cases.append(c)
                return
        raise AssertionError(f"no uniforms make search.{name} show what it names")

    add("dop.probability", "DOP, Eq. 2 as a probability (u_extra = U[0], u_pick = U[1]), "
        "epsilon-greedy roll-outs greedy in Q", {"rollout": "q"}, r[:1])
    add("dop.offset", "DOP, Eq. 2 as printed: Q >= lambda max Q + eps_A (offset), uniform "
        "roll-outs", {"eps_mode": "offset", "lam": 0.5, "eps_A": 0.3}, r[1:2])
    add("ties_value", "Eq. 3 in the search: unvisited candidates (+inf) tie, and go by Q "
        "first", {"H": 3, "descents": 1}, r[2:3])
    add("ties_u", "Eq. 3's ties of equal Q (every hi action is 1.0) go by U[2]: the "
        "floor(u n)-th tied action in index order", {"H": 3, "descents": 1}, r[3:4], q="flat")
    add("unvisited", "unvisited candidates score +inf: six descents of depth 1 visit every "
        "candidate of the root before any twice", {"H": 1, "descents": 6, "M": 1}, r[4:5])
    add("log_sum", "Eq. 3's log(sum eta) sums over every action of the node, not only over "
        "today's candidates (extras of Eq. 2 drawn with eps_A = 0.9 come and go)",
        {"H": 1, "descents": 8, "M": 1, "eps_A": 0.9}, r[5:6])
    add("bonus", "Eq. 3's bonus C sqrt(ln N / eta) decides between visited candidates: "
        "16 descents of depth 1 from one root", {"H": 1, "descents": 16, "M": 1,
                                                 "eps_mode": "offset", "lam": 0.8,
                                                 "eps_A": 0.0}, r[1:2])
    add("log_one", "log(1) = 0: with M = 1, the root's second visit scores its visited "
        "candidate Q + 0 (trace.scores)", {"H": 1, "descents": 3, "M": 1}, r[0:1])
    add("backup", "the backup adds M = 3 returns per step to every edge and node of the "
        "path: eta and visits count returns, not descents", {"H": 3, "M": 3, "descents": 1},
        r[1:2])
    add("revisit", "a noop (Q(s, 0) is the largest) puts the root on the path twice: it "
        "counts both times", {"H": 3, "descents": 1}, r[2:3], q="noop")
    add("terminal_root", "a terminal root is a node with no descent: action -1, no "
        "simulator call; then a root one step from the goal", GREEDY, [goal, near], q="goal")
    add("terminal_descent", "a step into the goal (Q favours it) ends the descent: M returns "
        "V(s') = r / (1 - gamma) backed up, no roll-out", GREEDY, [near], q="goal")
    add("terminal_mask", "terminal = 'mask': V(s') = 0, in the descent and in the roll-outs "
        "(which reach the goal)", {**GREEDY, "terminal": "mask", "rollout": "q"}, [two],
        q="goal")
    add("rollout_absorbing", "roll-outs greedy in Q reach the goal: G adds gamma^(j+1) r / "
        "(1 - gamma) there", {**GREEDY, "rollout": "q"}, [two], q="goal")
    add("rollout_eps", "roll-outs explore when U < rollout_eps, strictly: every explore "
        "uniform of the first step's roll-outs equals rollout_eps (greedy)", {"rollout": "q"},
        r[3:4], U=lambda p: _set(uniforms(rng, p, 1), (0, 0, 0, slice(off, None, 5)),
                                 p["rollout_eps"]))
    add("child_latest", "every executed step is noisy (U[3] = 0): its sample differs from the "
        "expansion's, and child and edge_reward hold the latest", {"H": 3}, r[4:5],
        U=lambda p: _set(_set(uniforms(rng, p, 1), (..., 3), 0.0), (..., 4), 0.5))
    add("node_order", "nodes are numbered as the tree meets them: per step the expansions' "
        "new states in action order, then the executed state", {"descents": 1}, r[5:6])
    add("expansion_noise", "noise 0.3: an expansion of action a steps with U[5 + 2a], "
        "U[6 + 2a]", {"noise": 0.3, "H": 3}, r[5:6])
    add("random_uct", "random-UCT: one candidate per visit, min(floor(U[0] A), A - 1), drawn "
        "again at every visit", {"rule": "one-random", "descents": 4}, r[0:1], q=None)
    add("vanilla_uct", "vanilla UCT: every action a candidate (125 expansions: simulator "
        "calls count them), the mean return in Eq. 3", {"rule": "all", "H": 1}, [corner],
        q=None)
    add("rollout_random", "uniform roll-outs: the action is min(floor(U[b+1] A), A - 1) when "
        "exploring, else min(floor(U[b+2] A), A - 1)", {"rollout_eps": 0.5}, r[1:2])
    first = solve({"roots": np.array([r[2]]), "U": uniforms(rng, b, 1)}, b,
                  fns={"q": nav_q("sparse")})[0]["executed.next_states"][0].tolist()
    add("persistent", "two training calls on one tree: the second root is a node of the "
        "first call; statistics accumulate", {"rollout": "q"}, [r[2], first])
    add("qr_table", "roll-outs greedy in their own table qr (pi^(i-1)), not in q",
        {"rollout": "q", "rollout_eps": 0.1}, [two], qr="goal")
    add("fill_rows", "no row preloaded: the kernel stops at each step that misses a row, the "
        "caller fills q's then qr's misses (fills.*) and it resumes; the same results as "
        "with every row there", {"rollout": "q", "descents": 1}, [r[3], r[4]], qr="goal",
        preload=False)
    add("tree_rollout", "random-UCT training: roll-outs greedy in the tree itself (its best "
        "mean edge), min(floor(U[b+2] A), A - 1) at a state it has not visited",
        {"rule": "one-random", "rollout": "tree", "descents": 3}, [r[5], r[5]], q=None)
    add("planner.dop", "three DOP planner decisions, each on a fresh tree, rows missing "
        "(speculation); the last root is terminal (action -1)",
        {"mode": "planner", "rollout": "q"}, [r[0], r[1], goal], preload=False)
    policy = _policy(rng)
    add("planner.uct", "random-UCT planner decisions, roll-outs greedy in a given training "
        "tree (policy.*), root action by visits", {"mode": "planner", "rule": "one-random",
                                                   "rollout": "tree", "root": "visits",
                                                   "descents": 4}, [r[2], r[3]], q=None,
        extra=policy)
    # the cases below came later: appended, so that the ones above keep their uniforms
    add("fill_shared", "no qr table and no row preloaded: the roll-outs' misses go to q's "
        "table, one batch after the table-0 batch, of the keys still missing then",
        {"rollout": "q", "descents": 2}, [r[0], r[1]], preload=False)
    add("planner.terminal", "a terminal planner decision's action is -1 (a caller draws the "
        "action to execute; the output does not hold it)",
        {"mode": "planner", "rule": "one-random", "descents": 2}, [r[4], goal], q=None)
    fetch = sims.make("fetch")
    add("fetch_terminal", "fetch (A = 10, its pose table an input): an executed step into the "
        "goal backs up V(s') = r / (1 - gamma) with r the reward of that step (0.948..., "
        "not 1)", {"task": "fetch", "target": fetch.target.tolist(),
                   "plant": fetch.plant.tolist(), "rule": "all", "H": 1, "M": 1,
                   "descents": 12, "rollout_cap": 3},
        [[fetch.goal[0] - 1, *fetch.goal[1:].tolist()]], q=None,
        extra={"valid": fetch.valid.copy()})
    add("planner.root_reward", "vanilla-UCT planner decisions whose root action is the "
        "best sampled reward of the root's edges (root 'reward', refdop's eval_root = "
        "reward, not the paper's): step (a) samples every action once, and the action "
        "differs from the one by mean", {"mode": "planner", "rule": "all", "root": "reward",
                                         "descents": 2}, [r[1], r[2]], q=None)
    return cases
