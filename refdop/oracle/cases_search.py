"""Oracle cases, stage `search`: the one search kernel (refdop.search.kernel), whole calls.

A case (kind `search`, docs/spec/search.md) is either

    mode 'calls'    K training calls UCT_DOP(roots[k]) in order on ONE tree that persists
                    (refdop.search.Search.run, stop-and-resume on missing Q rows), or
    mode 'planner'  K planner decisions, each on a fresh tree (refdop.search.plan,
                    speculating on missing Q rows),

on nav (one 'calls' case on fetch, whose steps read the case's pose table `valid`), with
every random choice an input: U [K, D, H, row_width], the uniforms of each (call,
descent, depth), laid out by role. Q comes from tables keyed by state key: q.* for
Eq. 2 and 3, optionally qr.* for the roll-outs' greedy action (else q's), each with the
rows `preloaded` before the first call (the others are missing: the kernel reports them
and the caller fills them from the table); policy.* is a tree whose greedy action the
planner's 'tree' roll-out reads. Outputs: every tree array (Tree.arrays(), node i the
i-th distinct state met), the root action, explored nodes and simulator calls per call,
and for 'calls' the counters, the executed and roll-out transitions, the per-step trace
(Eq. 3's scores, the returns) and the batches of filled rows.
"""

from __future__ import annotations

import numpy as np

from refdop.oracle.cases_sim import make_sim
from refdop.oracle.suite import OracleError, close, exact
from refdop.search import QRows, Search, SearchParams, Tree, plan
from refdop.search import kernel as K
from refdop.search.tree import node_of

SEARCH_PARAMS = ("H", "M", "C", "gamma", "eps_A", "eps_mode", "rollout_cap", "rollout_eps",
                 "descents", "terminal")
TRANSITIONS = ("states", "actions", "rewards", "next_states", "terminals")
TREE = ("node_key", "node_visits", "node_value_sum", "node_terminations", "node_depth",
        "node_terminal", "node_state", "child", "eta", "edge_value_sum", "edge_reward", "q",
        "candidate")
#: sums of discounted returns (the backup adds them one by one; another order changes the
#: last bits), rewards (nav: one division), Eq. 3's scores (one libm log each)
SUM_TOL = close(1e-10, 1e-10)
REWARD_TOL = close(1e-12, 1e-12)
SCORE_TOL = close(1e-12, 1e-12)
CAPACITY = 16  # the first tree's nodes: small, so that the cases grow it (no effect on results)


class Uniforms:
    """The `rng` of one Search.run call: serves that call's block U [D, H, W] once."""

    def __init__(self, block: np.ndarray):
        self.block = block

    def random(self, shape):
        if self.block is None or tuple(shape) != (1, *self.block.shape):
            raise OracleError(f"the search asked for uniforms of shape {tuple(shape)}, the case "
                              f"has {None if self.block is None else self.block.shape}")
        out, self.block = self.block[None].copy(), None
        return out


class _Source:
    """A case's Q table (keys [R], values [R, A]) as the q_fn of refdop.search.QRows; it
    logs every batch it is asked for (the fill order). With `fn` (building a case) a key
    the table lacks gets fn's row, and the table grows."""

    def __init__(self, sim, keys, values, what: str, log: list, table: int, fn=None,
                 speculative: bool = False):
        self.sim, self.what, self.log, self.table, self.fn = sim, what, log, table, fn
        self.speculative = speculative
        self.index = {int(k): i for i, k in enumerate(np.asarray(keys).tolist())}
        self.values = np.asarray(values, np.float64).reshape(len(self.index), sim.n_actions)

    def rows(self, keys, states=None) -> np.ndarray:
        missing = [i for i, k in enumerate(keys.tolist()) if k not in self.index]
        if missing and self.fn is not None:
            for i, k in zip(missing, self.fn(states[missing]), strict=True):
                self.index[int(keys[i])] = len(self.values)
                self.values = np.concatenate([self.values, k[None]])
        elif missing and self.speculative:  # a planner's pass through zero rows (module doc)
            return np.stack([self.values[self.index[k]] if k in self.index else
                             np.zeros(self.sim.n_actions) for k in keys.tolist()])
        elif missing:
            raise OracleError(f"{self.what}: the search needs the row of key "
                              f"{keys[missing[0]]}, which the table does not have")
        return self.values[[self.index[k] for k in keys.tolist()]]

    def __call__(self, states):
        keys = self.sim.keys(states)
        self.log.append((self.table, keys))
        return self.rows(keys, states)


def _tables(sim, inputs: dict, log: list, fns=None, speculative=False
            ) -> tuple[QRows, QRows, dict]:
    """QRows q and qr (qr is q when the case has no qr.* table), holding their preloaded
    rows, and their sources; roll-out misses of a shared table are logged as table 1 all
    the same. `fns` {name: q_fn} back tables that are being built."""
    out, sources = [], {}
    for name in ("q", "qr"):
        fn = (fns or {}).get(name)
        if f"{name}.keys" not in inputs and fn is None:
            out.append(out[0] if out else None)  # no q: the rule reads none; no qr: q's
            continue
        keys = inputs.get(f"{name}.keys", np.empty(0, np.int64))
        src = _Source(sim, keys, inputs.get(f"{name}.values", np.empty((0, sim.n_actions))),
                      f"{name} table", log, len(out), fn, speculative)
        rows = QRows(src, sim.n_actions, sim)
        pre = keys[np.asarray(inputs.get(f"{name}.preloaded", np.ones(len(keys))), bool)]
        if len(pre):
            rows.add(pre, src.rows(pre))
        out.append(rows)
        sources[name] = src
    return out[0], out[1], sources


def _sim(p: dict):
    return make_sim(p["task"], p)


def search_params(p: dict) -> SearchParams:
    return SearchParams(**{k: p[k] for k in SEARCH_PARAMS}, keep_rollouts=True)


def tree_outputs(tree: Tree) -> dict[str, np.ndarray]:
    """Tree.arrays() as the case records them: q and candidate rows only for nodes that
    were searched (eta row non-zero), edge rewards only for sampled edges (child >= 0);
    NaN, False and NaN elsewhere. A tree that was never cleared holds exactly that; a
    reused planner tree holds stale rows of earlier decisions there."""
    a = tree.arrays()
    searched = a["eta"].sum(1) > 0
    a["q"][~searched] = np.nan
    a["candidate"][~searched] = False
    a["edge_reward"][a["child"] < 0] = np.nan
    return {f"tree.{k}": a[k] for k in TREE}


def _policy_tree(sim, inputs: dict) -> Tree | None:
    """The tree the planner's 'tree' roll-out reads (policy.keys [P], .eta and .value_sum
    [P, A]), or None: the decision's own tree."""
    if "policy.keys" not in inputs:
        return None
    keys = inputs["policy.keys"]
    tr = Tree(sim.n_actions, sim.state_shape[0], max(1, len(keys)))
    arrays, zero = tr.kernel_arrays(), np.zeros(sim.state_shape[0], np.int64)
    for i, key in enumerate(keys.tolist()):
        n = node_of(arrays, np.int64(key), zero, 0, False)
        tr.eta[n], tr.edge_value_sum[n] = inputs["policy.eta"][i], inputs["policy.value_sum"][i]
    return tr


def _transitions(parts: list, field: str) -> dict[str, np.ndarray]:
    out = {f"{field}.{f}": np.concatenate([getattr(getattr(r, field), f) for r in parts])
           for f in TRANSITIONS}
    out[f"{field}.call"] = np.concatenate([np.full(len(getattr(r, field)), k, np.int64)
                                           for k, r in enumerate(parts)])
    return out


def _trace(results: list) -> dict[str, np.ndarray]:
    """Per (call, descent, depth): Eq. 3's scores [A] and the M returns G; NaN where no
    step was committed (after a terminal state, at a terminal root)."""
    scores = np.stack([r.trace.scores for r in results])
    G = np.stack([r.trace.G for r in results])
    taken = np.stack([r.trace.node for r in results]) >= 0
    scores[~taken], G[~taken] = np.nan, np.nan
    return {"trace.scores": scores, "trace.G": G}


def _fills(log: list) -> dict[str, np.ndarray]:
    n = [len(keys) for _, keys in log]
    return {"fills.keys": np.concatenate([keys for _, keys in log] or [np.empty(0, np.int64)]),
            "fills.table": np.repeat(np.array([t for t, _ in log], np.int64), n),
            "fills.batch": np.repeat(np.arange(len(log), dtype=np.int64), n)}


def _calls(sim, inputs: dict, p: dict, capacity: int, fns) -> tuple[dict, dict]:
    """mode 'calls': Search.run once per root on one tree, with the case's uniforms."""
    log: list = []
    q, qr, sources = _tables(sim, inputs, log, fns)
    search = Search(sim, p["rule"], search_params(p), capacity=capacity)
    if "valid" in inputs:  # fetch: the steps read the case's pose table, as sim.fetch.*
        search.consts = search.consts._replace(valid=inputs["valid"].astype(bool))
    results, action, explored, calls, counters = [], [], [], [], []
    for root, block in zip(inputs["roots"], inputs["U"], strict=True):
        r = search.run(root, p["lam"], Uniforms(block), q=q, rollout=p["rollout"], qr=qr,
                       trace=True)
        buf = search._buf  # the kernel's buffers of the call just finished
        c = buf.counters
        results.append(r)
        action.append(buf.action[0])
        explored.append(buf.explored[0])
        calls.append(buf.calls[0])
        counters.append([c[K.EXPANSIONS], c[K.CANDIDATES], c[K.SEARCHED]])
    out = {"action": np.array(action, np.int64), "explored": np.array(explored, np.int64),
           "calls": np.array(calls, np.int64), "counters": np.array(counters, np.int64),
           **tree_outputs(search.tree), **_transitions(results, "executed"),
           **_transitions(results, "rollouts"), **_trace(results)}
    if any(not np.all(inputs[f"{t}.preloaded"]) for t in ("q", "qr") if f"{t}.keys" in inputs):
        out.update(_fills(log))
    return out, {"sources": sources, "results": results, "tree": search.tree}


def _planner(sim, inputs: dict, p: dict, capacity: int, fns) -> tuple[dict, dict]:
    """mode 'planner': refdop.search.plan over every root (fresh trees, speculation), and
    the tree of the last decision."""
    q, _, sources = _tables(sim, inputs, [], fns, speculative=fns is None)
    if "qr" in sources:
        raise OracleError("a planner case reads one Q table (q.*): the planner's roll-outs "
                          "are greedy in the planning Q")
    if "valid" in inputs:
        raise OracleError("the planner cases are nav's: a fetch search case is mode 'calls'")
    sp, policy = search_params(p), _policy_tree(sim, inputs)
    A, S = sim.n_actions, sim.state_shape[0]
    roots, U = inputs["roots"], inputs["U"]
    if p["rule"] != "admissible" and p["rollout"] != "q":
        q = None
    action, explored, calls, _ = plan(sim, p["rule"], sp, p["lam"], roots, U, q, p["rollout"],
                                      policy, Tree(A, S, capacity), p["root"])
    _, _, _, last = plan(sim, p["rule"], sp, p["lam"], roots[-1:], U[-1:], q, p["rollout"],
                         policy, Tree(A, S, capacity), p["root"])
    return {"action": action, "explored": explored, "calls": calls,
            **tree_outputs(last)}, {"sources": sources, "results": [], "tree": last}


def solve(inputs: dict, p: dict, capacity: int = CAPACITY, fns=None) -> tuple[dict, dict]:
    """(outputs, {"sources": the Q tables' sources, "results": Search.run's results, with
    their traces}) of a search case; `fns` while building one."""
    if p.get("mode") not in ("calls", "planner"):
        raise OracleError(f"search mode must be 'calls' or 'planner', got {p.get('mode')!r}")
    sim = _sim(p)
    want = (len(inputs["roots"]), p["descents"], p["H"],
            K.row_width(sim.n_actions, p["M"], p["rollout_cap"]))
    if tuple(inputs["U"].shape) != want:
        raise OracleError(f"U has shape {list(inputs['U'].shape)}, the params say {list(want)}")
    run = _calls if p["mode"] == "calls" else _planner
    return run(sim, {k: np.ascontiguousarray(v) for k, v in inputs.items()}, p, capacity, fns)


def compute_search(inputs: dict, p: dict) -> dict:
    """kind search (module docstring)."""
    return solve(inputs, p)[0]


KINDS = {"search": compute_search}


def tolerances(outputs: dict) -> tuple[dict, tuple, tuple]:
    """(tolerance per field, the optional fields, the fields through libm)."""
    tol = {f: exact() for f in outputs}
    for f in ("tree.node_value_sum", "tree.edge_value_sum", "trace.G"):
        if f in outputs:
            tol[f] = SUM_TOL
    for f in ("tree.edge_reward", "executed.rewards", "rollouts.rewards"):
        if f in outputs:
            tol[f] = REWARD_TOL
    if "trace.scores" in outputs:
        tol["trace.scores"] = SCORE_TOL
    optional = tuple(f for f in outputs if f.startswith(("trace.", "fills.")))
    return tol, optional, tuple(f for f in ("trace.scores",) if f in outputs)
