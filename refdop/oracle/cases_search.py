"""Oracle cases, stage `search`: whole search calls UCT_DOP(s_t, lambda, eps_A) (Sec. 3.2).

A case is a fresh search (refdop.search.Search on nav) called once per root, with

    roots [calls, 6], lam [calls]              the search roots s_t and lambda_i
    q_table.keys [K], q_table.values [K, A]    the stub Q: a table over state keys
    rollout.keys [R], rollout.actions [R]      the roll-out policy's greedy action per key
                                               (epsilon-greedy, params.rollout; or none:
                                               uniform roll-outs)
    tape.*                                     every random draw, in order (tape.py)

and its outputs are the statistics the search leaves, keyed by state so that node
numbering is free: every node's key, visits, value sum, roll-out starts and terminal
flag; for each searched node (one whose candidate set was computed) its edges'
child keys, counts eta, value sums, rewards, Q and candidate set; the executed (and
kept roll-out) transitions; the explored/generated/expansion/simulator counters.
"""

from __future__ import annotations

import numpy as np

import sims
from refdop.agent.policy import EpsilonGreedy
from refdop.oracle.suite import Case, close, exact
from refdop.oracle.tape import Player, Recorder
from refdop.search import Search, SearchParams
from refdop.search import tree as T

TRANSITION_FIELDS = ("states", "actions", "rewards", "next_states", "terminals")
SUM_TOL = close(1e-9, 1e-9)  # sums of discounted returns: the backup order may differ
REWARD_TOL = close(1e-12, 1e-12)
PARAM_KEYS = ("H", "M", "C", "gamma", "eps_A", "eps_mode", "rollout_cap", "descents",
              "terminal", "keep_rollouts")


def stub_q(keys: np.ndarray, n_actions: int, boost: dict[int, int]) -> np.ndarray:
    """The stub's Q(s, a), a fixed function of the key (ties occur: 97 levels, 125
    actions), with Q(s, boost[key]) raised to 4 for the keys in `boost`."""
    a = np.arange(n_actions)
    q = ((keys[:, None] * 31 + a[None, :] * 17) % 97) / 97.0 * 3.0
    for k, row in enumerate(keys.tolist()):
        if row in boost:
            q[k, boost[row]] = 4.0
    return q


class _Table:
    """Rows looked up by exact state key (values [K, ...] over sorted keys [K])."""

    def __init__(self, sim, keys, values, what: str):
        self.sim, self.keys, self.values, self.what = sim, keys, values, what

    def __call__(self, states):
        k = self.sim.keys(states)
        at = np.minimum(np.searchsorted(self.keys, k), max(len(self.keys) - 1, 0))
        if len(self.keys) == 0 or np.any(self.keys[at] != k):
            raise AssertionError(f"{self.what}: key {k[self.keys[at] != k][0]} not in the table")
        return self.values[at]


class _Logged:
    """A function of the key that remembers which keys it was asked for."""

    def __init__(self, sim, fn):
        self.sim, self.fn, self.seen = sim, fn, set()

    def __call__(self, states):
        keys = self.sim.keys(states)
        self.seen.update(keys.tolist())
        return self.fn(keys)

    def table(self) -> tuple[np.ndarray, np.ndarray]:
        keys = np.array(sorted(self.seen), np.int64)
        return keys, self.fn(keys)


class _Greedy:
    def __init__(self, fn):
        self.fn = fn

    def act(self, states, rng=None):
        return np.asarray(self.fn(states), np.int64)


def _search(p: dict, q_fn, greedy_fn):
    sim = sims.make(p["task"], noise=p["noise"])
    params = SearchParams(**{k: p[k] for k in PARAM_KEYS})
    search = Search(sim, p["rule"], params, capacity=64)
    roll = None if greedy_fn is None else EpsilonGreedy(_Greedy(greedy_fn), p["rollout_eps"],
                                                        sim.n_actions).act
    return sim, search, roll


def _outputs(sim, search: Search, results) -> dict:
    tr, n = search.tree, search.tree.n_nodes
    order = np.argsort(tr.node_key[:n], kind="stable")
    key = tr.node_key[:n]
    out = {"node.key": key[order], "node.visits": tr.node_visits[:n][order],
           "node.value_sum": tr.node_value_sum[:n][order],
           "node.terminations": tr.node_terminations[:n][order],
           "node.terminal": tr.node_terminal[:n][order]}
    searched = order[tr.candidate[:n][order].any(1)]
    child = tr.child[searched]
    out.update({"edge.key": key[searched],
                "edge.child_key": np.where(child == T.UNEXPANDED, -1, key[np.maximum(child, 0)]),
                "edge.eta": tr.eta[searched], "edge.value_sum": tr.edge_value_sum[searched],
                "edge.reward": tr.edge_reward[searched], "edge.q": tr.q[searched],
                "edge.candidate": tr.candidate[searched]})
    for part in ("executed", "rollouts"):
        for f in TRANSITION_FIELDS:
            out[f"{part}.{f}"] = np.concatenate([getattr(getattr(r, part), f) for r in results])
        out[f"{part}.call"] = np.concatenate([np.full(len(getattr(r, part)), c, np.int64)
                                              for c, r in enumerate(results)])
    out["counters"] = np.array([search.explored.total, search.generated.total,
                                search.nodes_expanded, search.sim_calls], np.int64)
    out["candidates_mean"] = np.float64(search.candidates_mean())
    return out


def compute_search(inputs: dict, p: dict) -> dict:
    """kind search: replay the calls on the tape, with the stub Q and roll-out tables."""
    sim = sims.make(p["task"], noise=p["noise"])
    q_fn = greedy = None
    if "q_table.keys" in inputs:
        q_fn = _Table(sim, inputs["q_table.keys"], inputs["q_table.values"], "q_table")
    if "rollout.keys" in inputs:
        greedy = _Table(sim, inputs["rollout.keys"], inputs["rollout.actions"], "rollout")
    sim, search, roll = _search(p, q_fn, greedy)
    rng = Player({k[5:]: v for k, v in inputs.items() if k.startswith("tape.")})
    results = [search.run(s, float(lam), rng, q_fn=q_fn, rollout_policy=roll)
               for s, lam in zip(inputs["roots"], inputs["lam"], strict=True)]
    rng.finish()
    return _outputs(sim, search, results)


KINDS = {"search": compute_search}


def record(p: dict, roots, lams, seed, boost=None):
    """Run the calls on a recording Generator: (inputs, outputs of that run)."""
    sim = sims.make(p["task"], noise=p["noise"])
    boost = boost or {}
    q_log = _Logged(sim, lambda k: stub_q(k, sim.n_actions, boost)) if p["rule"] == "admissible" \
        else None
    g_log = (_Logged(sim, lambda k: stub_q(k, sim.n_actions, boost).argmax(1))
             if p["rollout"] == "eps-greedy" else None)
    sim, search, roll = _search(p, q_log, g_log)
    rng = Recorder(np.random.default_rng(seed))
    results = [search.run(np.asarray(s, np.int64), lam, rng, q_fn=q_log, rollout_policy=roll)
               for s, lam in zip(roots, lams, strict=True)]
    inputs = {"roots": np.asarray(roots, np.int64), "lam": np.asarray(lams, np.float64)}
    if q_log is not None:
        inputs["q_table.keys"], inputs["q_table.values"] = q_log.table()
    if g_log is not None:
        inputs["rollout.keys"], inputs["rollout.actions"] = g_log.table()
    inputs.update({f"tape.{k}": v for k, v in rng.arrays().items()})
    return inputs, _outputs(sim, search, results)


def _tolerances(out: dict) -> dict:
    tol = {f: exact() for f in out}
    for f in ("node.value_sum", "edge.value_sum", "candidates_mean"):
        tol[f] = SUM_TOL
    for f in ("edge.reward", "executed.rewards", "rollouts.rewards"):
        tol[f] = REWARD_TOL
    return tol


def _case(name: str, doc: str, p: dict, roots, lams, seed, boost=None) -> Case:
    inputs, out = record(p, roots, lams, seed, boost)
    return Case(f"search.{name}", "search", doc, p, inputs, tolerances=_tolerances(out))


def build(rng: np.random.Generator) -> list[Case]:
    nav = sims.make("nav")
    g = [15, 12, 3]
    roots = [nav.reset(rng).tolist() for _ in range(3)]
    base = {"task": "nav", "noise": 0.05, "rule": "admissible", "H": 4, "M": 3, "C": 0.7,
            "gamma": 0.8, "eps_A": 0.3, "eps_mode": "probability", "rollout_cap": 10,
            "descents": 1, "terminal": "absorbing", "keep_rollouts": False,
            "rollout": "eps-greedy", "rollout_eps": 0.1}
    near, goal = [14, 12, 3, *g], [15, 12, 3, *g]
    near_key = int(nav.key(np.array(near)))
    seeds = rng.integers(0, 2**31, 6)
    return [
        _case("dop.probability", "DOP (Eq. 2 read as a probability), three calls from "
              "random roots sharing one tree; epsilon-greedy roll-outs on a greedy table",
              base, roots, [0.5, 0.5, 0.55], seeds[0]),
        _case("dop.offset", "DOP with Eq. 2 as printed (offset), two descents per call, "
              "roll-out transitions kept", {**base, "eps_mode": "offset", "descents": 2,
                                            "keep_rollouts": True}, roots[:2], [0.6, 0.6],
              seeds[1]),
        _case("dop.terminal_absorbing", "a root one step from the goal, whose Q favours the "
              "goal: terminal executions (G = r / (1 - gamma)) and a terminal root (no descent)",
              base, [near, goal, near], [0.5, 0.5, 0.5], seeds[2], {near_key: 3}),
        _case("dop.terminal_mask", "as terminal_absorbing with terminal = 'mask' (V = 0)",
              {**base, "terminal": "mask"}, [near, near], [0.5, 0.5], seeds[3], {near_key: 3}),
        _case("vanilla_uct", "vanilla UCT: every action a candidate, the mean return in Eq. 3, "
              "uniform roll-outs", {**base, "rule": "all", "H": 2, "M": 2, "rollout": "none"},
              roots[:2], [0.5, 0.5], seeds[4]),
        _case("random_uct", "random-UCT: one uniformly random candidate per visit",
              {**base, "rule": "one-random", "rollout": "none"}, roots, [0.5] * 3, seeds[5]),
    ]
