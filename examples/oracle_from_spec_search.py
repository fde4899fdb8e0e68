"""UCT_DOP, from docs/spec/search.md (and selection.md for Eq. 2 and 3); written from the
documents alone (see oracle_from_spec.py).

A transposition-table tree, plan-then-commit steps, roll-outs, the backup, the missing-row
protocol (stop and resume for training calls, speculation for planner decisions). On nav,
and on fetch for the case that runs there (its steps read the case's pose table).
"""
import math

import numpy as np
from oracle_from_spec import (
    NAV_A,
    eq2_mask,
    eq3_scores,
    eq3_select,
    nav_key,
    nav_step,
    nav_terminal,
)


class Simulator:
    """What the search needs of a task: A, the state length d, key, step, terminal."""

    def __init__(self, p, x):
        if p["task"] == "fetch":
            import oracle_from_spec_sims as fs
            self.A, self.d, self.key = 10, 5, fs.fetch_key
            valid, target, plant = x["valid"], p["target"], p["plant"]
            self.step = lambda s, a, u0, u1: fs.fetch_step(s, a, u0, u1, p["noise"], valid,
                                                           target, plant)
            self.terminal = lambda s: fs.fetch_reward_terminal(s, target, plant)[1]
        else:
            self.A, self.d, self.key, self.terminal = NAV_A, 6, nav_key, nav_terminal
            self.step = lambda s, a, u0, u1: nav_step(s, a, u0, u1, p["noise"])


class QTable:
    """Q(s, .) by key; a row reads as zeros (and is a miss) until it is present."""

    def __init__(self, keys, values, preloaded):
        self.rows = {int(k): values[i] for i, k in enumerate(keys)}
        self.present = {int(k) for k, p in zip(keys, preloaded, strict=True) if p}
        self.A = values.shape[1]

    def lookup(self, key, misses):
        if key in self.present:
            return self.rows[key]
        misses.append(key)
        return np.zeros(self.A)


class Tree:
    def __init__(self, sim):
        self.sim = sim
        self.index = {}
        self.key, self.state, self.depth, self.terminal = [], [], [], []
        self.visits, self.value_sum, self.terminations = [], [], []
        self.child, self.eta, self.edge_value_sum, self.edge_reward = [], [], [], []
        self.q, self.candidate = [], []

    def __len__(self):
        return len(self.key)

    def node(self, s, depth, terminal):
        """The node of s: the existing one, or a new one numbered next."""
        k, A = self.sim.key(s), self.sim.A
        if k in self.index:
            return self.index[k]
        i = len(self.key)
        self.index[k] = i
        self.key.append(k)
        self.state.append(tuple(s))
        self.depth.append(depth)
        self.terminal.append(bool(terminal))
        self.visits.append(0)
        self.value_sum.append(0.0)
        self.terminations.append(0)
        self.child.append(np.full(A, -1, np.int64))
        self.eta.append(np.zeros(A, np.int64))
        self.edge_value_sum.append(np.zeros(A))
        self.edge_reward.append(np.full(A, np.nan))
        self.q.append(np.full(A, np.nan))
        self.candidate.append(np.zeros(A, bool))
        return i

    def greedy_edge(self, key):
        """The visited edge with the largest mean (lowest index on ties); None if none."""
        i = self.index.get(key)
        if i is None:
            return None
        return best_mean_edge(self.eta[i], self.edge_value_sum[i])

    def outputs(self):
        n, A, d = len(self.key), self.sim.A, self.sim.d
        f = lambda rows, dt, shape: np.array(rows, dt).reshape(shape)  # noqa: E731
        return {"tree.node_key": f(self.key, np.int64, (n,)),
                "tree.node_visits": f(self.visits, np.int64, (n,)),
                "tree.node_value_sum": f(self.value_sum, np.float64, (n,)),
                "tree.node_terminations": f(self.terminations, np.int64, (n,)),
                "tree.node_depth": f(self.depth, np.int32, (n,)),
                "tree.node_terminal": f(self.terminal, bool, (n,)),
                "tree.node_state": f(self.state, np.int64, (n, d)),
                "tree.child": f(self.child, np.int32, (n, A)),
                "tree.eta": f(self.eta, np.int64, (n, A)),
                "tree.edge_value_sum": f(self.edge_value_sum, np.float64, (n, A)),
                "tree.edge_reward": f(self.edge_reward, np.float64, (n, A)),
                "tree.q": f(self.q, np.float64, (n, A)),
                "tree.candidate": f(self.candidate, bool, (n, A))}


class PolicyTree:
    """The given training tree of a planner case (inputs policy.*)."""

    def __init__(self, keys, eta, value_sum):
        self.rows = {int(k): (eta[i], value_sum[i]) for i, k in enumerate(keys)}

    def greedy_edge(self, key):
        if key not in self.rows:
            return None
        return best_mean_edge(*self.rows[key])


def best_mean_edge(eta, value_sum):
    best, best_mean = None, -math.inf
    for a in range(len(eta)):
        if eta[a] > 0 and (best is None or value_sum[a] / eta[a] > best_mean):
            best, best_mean = a, value_sum[a] / eta[a]
    return best


def root_action(tree, n0, rule):
    eta, vs = tree.eta[n0], tree.edge_value_sum[n0]
    if rule == "reward":
        best = -1
        for a in range(len(eta)):
            if tree.child[n0][a] != -1 and (best < 0 or
                                            tree.edge_reward[n0][a] > tree.edge_reward[n0][best]):
                best = a
        return best
    if rule == "mean":
        a = best_mean_edge(eta, vs)
        return -1 if a is None else a
    best = -1
    for a in range(len(eta)):
        if eta[a] > 0 and (best < 0 or eta[a] > eta[best] or
                           (eta[a] == eta[best] and vs[a] / eta[a] > vs[best] / eta[best])):
            best = a
    return best


def pick(u, n):
    return min(int(math.floor(u * n)), n - 1)


class Search:
    def __init__(self, p, x):
        self.p = p
        self.sim = Simulator(p, x)
        self.A, self.key, self.step = self.sim.A, self.sim.key, self.sim.step
        self.q = QTable(x["q.keys"], x["q.values"], x["q.preloaded"]) if "q.keys" in x else None
        self.qr = (QTable(x["qr.keys"], x["qr.values"], x["qr.preloaded"]) if "qr.keys" in x
                   else None)
        self.policy = PolicyTree(x["policy.keys"], x["policy.eta"], x["policy.value_sum"]) \
            if "policy.keys" in x else None
        self.tree = Tree(self.sim)
        self.fills = []  # (key, table, batch)
        self.n_batches = 0

    def value_of_terminal(self, r):
        return r / (1 - self.p["gamma"]) if self.p["terminal"] == "absorbing" else 0.0

    # -------------------------------------------------------------- plan
    def plan(self, s, n, u):
        """Everything one step decides, reading the tree only. Returns a dict and the misses."""
        p, tree, A = self.p, self.tree, self.A
        miss0, miss1 = [], []
        v = None
        if p["rule"] == "admissible":
            v = self.q.lookup(self.key(s), miss0)
            mask = eq2_mask(v, p["lam"], p["eps_A"], u[0], u[1], p["eps_mode"])
            scores, term = eq3_scores(v, tree.eta[n], mask, p["C"], "q")
        else:
            if p["rule"] == "all":
                mask = np.ones(A, bool)
            else:  # one-random
                mask = np.zeros(A, bool)
                mask[pick(u[0], A)] = True
            scores, term = eq3_scores(tree.edge_value_sum[n], tree.eta[n], mask, p["C"], "mean")
        a = eq3_select(scores, term, u[2])
        s2, r, t = self.step(s, a, u[3], u[4])
        rollouts = []
        if t:
            G = [self.value_of_terminal(r)] * p["M"]
        else:
            G = [self.rollout(s2, m, u, rollouts, miss1) for m in range(p["M"])]
        return dict(v=v, mask=mask, scores=scores, a=a, s2=s2, r=r, t=t, G=G,
                    rollouts=rollouts), miss0, miss1

    def rollout(self, s, m, u, record, misses):
        p, A = self.p, self.A
        cap = p["rollout_cap"]
        x, g, c = s, 0.0, 1.0
        for j in range(cap):
            b = 5 + 2 * A + 5 * (m * cap + j)
            a = None
            if u[b] < p["rollout_eps"]:
                a = pick(u[b + 1], A)
            elif p["rollout"] == "q":
                table = self.qr if self.qr is not None else self.q
                a = int(np.argmax(table.lookup(self.key(x), misses)))
            elif p["rollout"] == "tree":
                source = self.policy if self.policy is not None else self.tree
                a = source.greedy_edge(self.key(x))
            if a is None:
                a = pick(u[b + 2], A)
            x2, r, t = self.step(x, a, u[b + 3], u[b + 4])
            record.append((x, a, r, x2, t))
            g = g + c * r
            c = c * p["gamma"]
            if t:
                g = g + c * self.value_of_terminal(r)
                break
            x = x2
        return g

    def fill(self, miss0, miss1):
        """One batch per table, distinct keys in order of first appearance, not yet present."""
        for misses, table_id in ((miss0, 0), (miss1, 1)):
            table = self.q if table_id == 0 or self.qr is None else self.qr
            out_id = 1 if (table_id == 1 and self.qr is not None) else 0
            batch = []
            for k in misses:
                if k not in table.present and k not in batch:
                    batch.append(k)
            if not batch:
                continue
            for k in batch:
                table.present.add(k)
                self.fills.append((k, out_id, self.n_batches))
            self.n_batches += 1

    # ------------------------------------------------------------ commit
    def commit(self, s, n, h, u, plan, path, stats):
        tree, p = self.tree, self.p
        for b in range(self.A):
            if plan["mask"][b] and tree.child[n][b] == -1:
                sb, rb, tb = self.step(s, b, u[5 + 2 * b], u[6 + 2 * b])
                tree.child[n][b] = tree.node(sb, h, tb)
                tree.edge_reward[n][b] = rb
                stats["expansions"] += 1
                stats["calls"] += 1
        if p["rule"] == "admissible":
            tree.q[n] = np.array(plan["v"], np.float64)
        tree.candidate[n] = plan["mask"].copy()
        nh = tree.node(plan["s2"], h, plan["t"])
        tree.child[n][plan["a"]] = nh
        tree.edge_reward[n][plan["a"]] = plan["r"]
        stats["calls"] += 1 + len(plan["rollouts"])
        stats["candidates"] += int(plan["mask"].sum())
        stats["searched"] += 1
        path.append((n, plan["a"], plan["r"]))
        self.backup(path, nh, plan["G"])
        return nh

    def backup(self, path, leaf, G):
        tree, M, gamma = self.tree, self.p["M"], self.p["gamma"]
        G = list(G)
        tree.terminations[leaf] += M
        tree.visits[leaf] += M
        for g in G:
            tree.value_sum[leaf] += g
        for n, a, r in reversed(path):
            for m in range(M):
                G[m] = r + gamma * G[m]
                tree.edge_value_sum[n][a] += G[m]
                tree.value_sum[n] += G[m]
            tree.eta[n][a] += M
            tree.visits[n] += M

    # --------------------------------------------------------------- a call
    def call(self, root, U, resume, trace=None, record=None):
        """One call (decision) from root. resume: stop a step that missed a row, fill and
        plan it again (mode calls); otherwise read zero rows and return the misses."""
        p, tree = self.p, self.tree
        stats = dict(expansions=0, candidates=0, searched=0, calls=0)
        all_misses = ([], [])
        root = tuple(int(v) for v in root)
        n0 = tree.node(root, 0, self.sim.terminal(root))
        if tree.terminal[n0]:
            return -1, stats, all_misses
        for d in range(p["descents"]):
            s, n, path = root, n0, []
            for h in range(1, p["H"] + 1):
                u = U[d, h - 1]
                while True:
                    plan, miss0, miss1 = self.plan(s, n, u)
                    if not (miss0 or miss1):
                        break
                    if not resume:
                        all_misses[0].extend(miss0)
                        all_misses[1].extend(miss1)
                        break
                    self.fill(miss0, miss1)
                if trace is not None:
                    trace["scores"][d, h - 1] = plan["scores"]
                    trace["G"][d, h - 1] = plan["G"]
                n_next = self.commit(s, n, h, u, plan, path, stats)
                if record is not None:
                    record["executed"].append((s, plan["a"], plan["r"], plan["s2"], plan["t"]))
                    record["rollouts"].extend(plan["rollouts"])
                s, n = plan["s2"], n_next
                if plan["t"]:
                    break
        return root_action(tree, n0, p["root"]), stats, all_misses


def transitions(rows, calls, prefix, d):
    n = len(rows)
    return {f"{prefix}.states": np.array([r[0] for r in rows], np.int64).reshape(n, d),
            f"{prefix}.actions": np.array([r[1] for r in rows], np.int64).reshape(n),
            f"{prefix}.rewards": np.array([r[2] for r in rows], np.float64).reshape(n),
            f"{prefix}.next_states": np.array([r[3] for r in rows], np.int64).reshape(n, d),
            f"{prefix}.terminals": np.array([r[4] for r in rows], bool).reshape(n),
            f"{prefix}.call": np.array(calls, np.int64).reshape(n)}


def solve_search(case, x):
    p = case["params"]
    search = Search(p, x)
    K, D, H = x["U"].shape[:3]
    actions, explored, calls = [], [], []
    if p["mode"] == "calls":
        counters, executed, ex_call, rollouts, ro_call = [], [], [], [], []
        scores = np.full((K, D, H, search.A), np.nan)
        G = np.full((K, D, H, p["M"]), np.nan)
        for k in range(K):
            record = {"executed": [], "rollouts": []}
            a, st, _ = search.call(x["roots"][k], x["U"][k], True,
                                   {"scores": scores[k], "G": G[k]}, record)
            actions.append(a)
            explored.append(len(search.tree))
            calls.append(st["calls"])
            counters.append((st["expansions"], st["candidates"], st["searched"]))
            executed += record["executed"]
            ex_call += [k] * len(record["executed"])
            rollouts += record["rollouts"]
            ro_call += [k] * len(record["rollouts"])
        out = {"counters": np.array(counters, np.int64).reshape(K, 3), "trace.scores": scores,
               "trace.G": G, **transitions(executed, ex_call, "executed", search.sim.d),
               **transitions(rollouts, ro_call, "rollouts", search.sim.d)}
        if search.fills:
            out["fills.keys"] = np.array([f[0] for f in search.fills], np.int64)
            out["fills.table"] = np.array([f[1] for f in search.fills], np.int64)
            out["fills.batch"] = np.array([f[2] for f in search.fills], np.int64)
    else:  # planner: a fresh tree per decision, run again until no row is missing
        out = {}
        for k in range(K):
            while True:
                search.tree = Tree(search.sim)
                a, st, (miss0, miss1) = search.call(x["roots"][k], x["U"][k], False)
                if not (miss0 or miss1):
                    break
                search.fill(miss0, miss1)
            actions.append(a)
            explored.append(len(search.tree))
            calls.append(st["calls"])
    out.update({"action": np.array(actions, np.int64), "explored": np.array(explored, np.int64),
                "calls": np.array(calls, np.int64), **search.tree.outputs()})
    return {k: v for k, v in out.items() if k in case["outputs"]}
