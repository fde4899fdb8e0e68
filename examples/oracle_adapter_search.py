"""The search stage of the reference adapter: UCT_DOP from docs/spec/search.md, in NumPy.

examples/oracle_adapter.py re-derives every other stage; this file re-derives the
search cases (`search.*`) from the specification alone: nav's step (and fetch's, given
its pose table), Eq. 2 and 3, the tree, the roll-outs, the backup, the missing-row
protocol. It never imports refdop.

    refdop-oracle export vectors
    python examples/oracle_adapter_search.py vectors --out results
    refdop-oracle check vectors --results results --select "search.*"
"""

from __future__ import annotations

import argparse
import fnmatch
import json
import math
import pathlib
import sys

import numpy as np

CASES = "search.*"  # for --select
SCHEMA_VERSION = 2
TREE = ("node_key", "node_visits", "node_value_sum", "node_terminations", "node_depth",
        "node_terminal", "node_state", "child", "eta", "edge_value_sum", "edge_reward", "q",
        "candidate")
TRANSITION = ("states", "actions", "rewards", "next_states", "terminals")


# --- nav (docs/spec/nav.md) -------------------------------------------------------------------
def nav_key(s):
    return s[0] + 16 * s[1] + 256 * s[2] + 4096 * (s[3] + 16 * s[4] + 256 * s[5])


def nav_terminal(s):
    return s[0] == s[3] and s[1] == s[4] and s[2] == s[5]


def nav_move(cell, m):
    r, c = divmod(cell, 4)
    r, c = ((r, c), (r - 1, c), (r + 1, c), (r, c + 1), (r, c - 1))[m]
    return cell if not (0 <= r < 4 and 0 <= c < 4) else 4 * r + c


def nav_step(s, a, u0, u1, noise):
    """(s', r, terminal): the noise, the moves, the collision rounds, r = 1 - D / 18."""
    if u0 < noise:
        a = min(int(u1 * 125), 124)
    p = list(s[:3])
    d = [nav_move(p[j], (a // 5 ** j) % 5) for j in range(3)]
    while True:
        back = [i for i in range(3) if d[i] != p[i] and any(
            d[i] == d[j] or (d[i] == p[j] and d[j] == p[i]) for j in range(3) if j != i)]
        if not back:
            break
        d = [p[i] if i in back else d[i] for i in range(3)]
    dist = sum(abs(x // 4 - g // 4) + abs(x % 4 - g % 4) for x, g in zip(d, s[3:], strict=True))
    return d + list(s[3:]), 1.0 - dist / 18.0, dist == 0


# --- fetch (docs/spec/fetch.md): the step reads the case's pose table ---------------------------
F_AXIS, F_DELTA = (2, 2, 0, 0, 1, 1, 3, 3, 4, 4), (1, -1, 1, -1, -1, 1, 1, -1, 1, -1)
F_DIMS, F_ORIGIN, F_STEP, F_ANGLE = (15, 13, 12, 9, 9), (0.20, -0.30, 0.05), 0.05, math.radians(15)


def fetch_key(s):
    return (((s[0] * 13 + s[1]) * 12 + s[2]) * 9 + s[3]) * 9 + s[4]


def fetch_outcome(n, p):
    """(r, terminal) of pose n, in fetch.md's order."""
    (tx, ty, tz), (px, py, _, h) = p["target"], p["plant"]
    dt2 = do2 = 0.0
    for i, (t, c) in enumerate(((tx, px), (ty, py), (tz, h / 2))):
        q = F_ORIGIN[i] + F_STEP * n[i]
        dt2 += (q - t) ** 2
        do2 += (q - c) ** 2
    dt, phi, psi = math.sqrt(dt2), abs(n[3] - 4) * F_ANGLE, abs(n[4] - 4) * F_ANGLE
    r = (0.55 * (1 / (1 + dt / 0.1)) + 0.15 * min(1.0, math.sqrt(do2) / 0.4)
         + 0.15 * (1 / (1 + phi / F_ANGLE)) + 0.15 * (1 / (1 + psi / F_ANGLE)))
    return r, dt <= 0.025 and phi <= 0.5 * F_ANGLE and psi <= 0.5 * F_ANGLE


def fetch_step(s, a, u0, u1, p, valid):
    if u0 < p["noise"]:
        a = min(int(u1 * 10), 9)
    n, j = list(s), F_AXIS[a]
    if 0 <= s[j] + F_DELTA[a] < F_DIMS[j]:
        n[j] = s[j] + F_DELTA[a]
        if not valid[n[0], n[1], n[2], n[3]]:
            n[j] = s[j]
    return (n, *fetch_outcome(n, p))


class Task:
    """The simulator of a case: A actions, states of d integers, key, step, terminal."""

    def __init__(self, p, x):
        if p["task"] == "fetch":
            self.A, self.d, self.key = 10, 5, fetch_key
            self.step = lambda s, a, u0, u1: fetch_step(s, a, u0, u1, p, x["valid"])
            self.terminal = lambda s: fetch_outcome(s, p)[1]
        else:
            self.A, self.d, self.key, self.terminal = 125, 6, nav_key, nav_terminal
            self.step = lambda s, a, u0, u1: nav_step(s, a, u0, u1, p["noise"])


# --- Eq. 2 and Eq. 3 (docs/spec/selection.md) -------------------------------------------------
def admissible(q, lam, eps, mode, u_extra, u_pick):
    top = q.max()
    threshold = lam * top + eps if mode == "offset" else lam * top
    mask = (q >= threshold) | (q == top)
    if mode == "probability" and u_extra < eps:
        outside = np.flatnonzero(~mask)
        if len(outside):
            mask[outside[min(int(u_pick * len(outside)), len(outside) - 1)]] = True
    return mask


def value_terms(values, eta, mean):
    """Q (DOP), or the mean backed-up return, 0 while unvisited (the UCT baselines)."""
    if not mean:
        return values
    return np.where(eta > 0, values / np.maximum(eta, 1), 0.0)


def scores(values, eta, mask, C, mean):
    total = int(eta.sum())
    L = math.log(total) if total > 0 else 0.0
    v = value_terms(values, eta, mean)
    out = v + C * np.sqrt(L / np.maximum(eta, 1))
    out[eta == 0] = math.inf
    out[~mask] = -math.inf
    return out


def select(sc, values, eta, mean, u):
    v = value_terms(values, eta, mean)
    tied = np.flatnonzero(sc == sc.max())
    tied = tied[v[tied] == v[tied].max()]
    return int(tied[min(int(u * len(tied)), len(tied) - 1)])


# --- the tree -----------------------------------------------------------------------------------
class Tree:
    """Nodes by key, in creation order (docs/spec/search.md, "The tree")."""

    def __init__(self, task):
        self.task, self.index, self.n = task, {}, {f: [] for f in TREE}

    def node(self, s, depth, terminal):
        A, key = self.task.A, self.task.key(s)
        if key not in self.index:
            self.index[key] = len(self.index)
            for f, v in (("node_key", key), ("node_visits", 0), ("node_value_sum", 0.0),
                         ("node_terminations", 0), ("node_depth", depth),
                         ("node_terminal", terminal), ("node_state", list(s)),
                         ("child", np.full(A, -1)), ("eta", np.zeros(A, np.int64)),
                         ("edge_value_sum", np.zeros(A)), ("edge_reward", np.full(A, np.nan)),
                         ("q", np.full(A, np.nan)), ("candidate", np.zeros(A, bool))):
                self.n[f].append(v)
        return self.index[key]

    def greedy(self, key):
        """The best mean visited edge of the node of key, or None."""
        if key not in self.index:
            return None
        i = self.index[key]
        return greedy_edge(self.n["eta"][i], self.n["edge_value_sum"][i])

    def arrays(self):
        dtypes = {"child": np.int32, "node_depth": np.int32, "node_terminal": bool,
                  "node_value_sum": np.float64}
        out, A = {}, self.task.A
        for f in TREE:
            rows = self.n[f]
            a = np.array(rows, dtypes.get(f)) if rows else np.empty(
                (0, *((A,) if f in ("child", "eta", "edge_value_sum", "edge_reward", "q",
                                    "candidate") else (self.task.d,) if f == "node_state"
                      else ())))
            out[f"tree.{f}"] = a.astype(dtypes.get(f, a.dtype))
        return out


def greedy_edge(eta, vsum):
    seen = np.flatnonzero(eta > 0)
    if not len(seen):
        return None
    return int(seen[np.argmax(vsum[seen] / eta[seen])])


def root_action(eta, vsum, mode, child=None, edge_reward=None):
    if mode == "reward":
        sampled = np.flatnonzero(np.asarray(child) != -1)
        return int(sampled[np.argmax(np.asarray(edge_reward)[sampled])]) if len(sampled) else -1
    seen = np.flatnonzero(eta > 0)
    if not len(seen):
        return -1
    mean = vsum[seen] / eta[seen]
    if mode == "mean":
        return int(seen[np.argmax(mean)])
    top = seen[eta[seen] == eta[seen].max()]
    return int(top[np.argmax(vsum[top] / eta[top])])


class PolicyTree:
    """The planner's given policy tree (policy.*)."""

    def __init__(self, x):
        self.rows = {int(k): (x["policy.eta"][i], x["policy.value_sum"][i])
                     for i, k in enumerate(x["policy.keys"].tolist())}

    def greedy(self, key):
        return greedy_edge(*self.rows[key]) if key in self.rows else None


# --- Q tables and missing rows ------------------------------------------------------------------
class Table:
    """A case's Q table: every row, and which of them are present. A search that needs a
    row the table lacks has gone where refdop's did not: it reads zeros there (and the
    check shows where the outputs part)."""

    def __init__(self, x, name, task):
        self.task = task
        self.rows = {int(k): x[f"{name}.values"][i] for i, k in enumerate(x[f"{name}.keys"])}
        self.present = {int(k) for k, p in zip(x[f"{name}.keys"], x[f"{name}.preloaded"],
                                                strict=True) if p}

    def lookup(self, s, table, misses):
        key = self.task.key(s)
        if key in self.present:
            return self.rows.get(key, np.zeros(self.task.A))
        misses.append((key, table))
        return None

    def fill(self, keys, log, label):
        """One batch: the distinct keys in order of first appearance, not present yet."""
        batch = [k for i, k in enumerate(keys) if k not in keys[:i] and k not in self.present]
        if batch:
            self.present.update(batch)
            log.append((label, batch))


# --- the search -----------------------------------------------------------------------------------
class Search:
    def __init__(self, p, x):
        self.p, self.x, self.task = p, x, Task(p, x)
        self.A, self.key = self.task.A, self.task.key
        self.q = Table(x, "q", self.task) if "q.keys" in x else None
        self.qr = Table(x, "qr", self.task) if "qr.keys" in x else self.q
        self.policy = PolicyTree(x) if "policy.keys" in x else None
        self.tree, self.log = Tree(self.task), []
        self.executed, self.rollouts = [], []

    def V(self, r):
        return r / (1.0 - self.p["gamma"]) if self.p["terminal"] == "absorbing" else 0.0

    def step(self, s, a, u0, u1):
        return self.task.step(s, a, u0, u1)

    def plan(self, s, n, u, misses):
        """Steps (a)-(d): read only."""
        p, t, A = self.p, self.tree.n, self.A
        v = np.zeros(A)
        if p["rule"] == "admissible":
            row = self.q.lookup(s, 0, misses)
            v = np.array(row) if row is not None else v
            mask = admissible(v, p["lam"], p["eps_A"], p["eps_mode"], u[0], u[1])
        elif p["rule"] == "all":
            mask = np.ones(A, bool)
        else:
            mask = np.zeros(A, bool)
            mask[min(int(u[0] * A), A - 1)] = True
        mean = p["rule"] != "admissible"
        values = t["edge_value_sum"][n] if mean else v
        sc = scores(values, t["eta"][n], mask, p["C"], mean)
        a = select(sc, values, t["eta"][n], mean, u[2])
        s2, r, term = self.step(s, a, u[3], u[4])
        G, ro = [self.V(r)] * p["M"], []
        if not term:
            G = [self.rollout(s2, u, m, ro, misses) for m in range(p["M"])]
        return dict(v=v, mask=mask, scores=sc, a=a, s2=s2, r=r, t=term, G=G, ro=ro)

    def rollout(self, x, u, m, ro, misses):
        p, g, c, A = self.p, 0.0, 1.0, self.A
        policy = self.policy if self.policy is not None else self.tree
        for j in range(p["rollout_cap"]):
            b = 5 + 2 * A + 5 * (m * p["rollout_cap"] + j)
            a = None
            if u[b] < p["rollout_eps"]:
                a = min(int(u[b + 1] * A), A - 1)
            elif p["rollout"] == "q":
                row = self.qr.lookup(x, 1, misses)
                a = int(np.argmax(row)) if row is not None else 0
            elif p["rollout"] == "tree":
                a = policy.greedy(self.key(x))
            if a is None:
                a = min(int(u[b + 2] * A), A - 1)
            x2, r, t = self.step(x, a, u[b + 3], u[b + 4])
            ro.append((x, a, r, x2, t))
            g += c * r
            c *= p["gamma"]
            if t:
                g += c * self.V(r)
                break
            x = x2
        return g

    def commit(self, s, n, h, u, st, path, call):
        """Steps (e)-(h)."""
        p, tr = self.p, self.tree
        t, calls = tr.n, 1 + len(st["ro"])
        for b in np.flatnonzero(st["mask"]).tolist():
            if t["child"][n][b] == -1:
                sb, rb, tb = self.step(s, b, u[5 + 2 * b], u[6 + 2 * b])
                t["child"][n][b] = tr.node(sb, h, tb)
                t["edge_reward"][n][b] = rb
                calls += 1
                self.counts[0] += 1
        if p["rule"] == "admissible":
            t["q"][n] = st["v"]
        t["candidate"][n] = st["mask"]
        self.counts[1] += int(st["mask"].sum())
        self.counts[2] += 1
        n2 = tr.node(st["s2"], h, st["t"])
        t["child"][n][st["a"]], t["edge_reward"][n][st["a"]] = n2, st["r"]
        path.append((n, st["a"], st["r"], n2))
        self.executed.append((s, st["a"], st["r"], st["s2"], st["t"], call))
        self.rollouts += [(*row, call) for row in st["ro"]]
        self.backup(path, st["G"])
        return calls

    def backup(self, path, G):
        t, M, gamma = self.tree.n, self.p["M"], self.p["gamma"]
        G = list(G)
        leaf = path[-1][3]
        t["node_terminations"][leaf] += M
        t["node_visits"][leaf] += M
        for g in G:
            t["node_value_sum"][leaf] += g
        for n, a, r, _ in reversed(path):
            for m in range(M):
                G[m] = r + gamma * G[m]
                t["edge_value_sum"][n][a] += G[m]
                t["node_value_sum"][n] += G[m]
            t["eta"][n][a] += M
            t["node_visits"][n] += M

    def call(self, root, U, k, speculate):
        """One call (decision) from root; returns (action, explored, calls, trace, misses)."""
        p, tr = self.p, self.tree
        D, H = p["descents"], p["H"]
        trace = (np.full((D, H, self.A), np.nan), np.full((D, H, p["M"]), np.nan))
        n0, calls, missed = tr.node(root, 0, self.task.terminal(root)), 0, []
        for d in range(D if not tr.n["node_terminal"][n0] else 0):
            s, n, path = list(root), n0, []
            for h in range(1, H + 1):
                u = U[d, h - 1]
                while True:
                    misses = []
                    st = self.plan(s, n, u, misses)
                    if not misses or speculate:
                        break
                    self.fill(misses)
                missed += misses
                calls += self.commit(s, n, h, u, st, path, k)
                trace[0][d, h - 1], trace[1][d, h - 1] = st["scores"], st["G"]
                s, n = st["s2"], path[-1][3]
                if st["t"]:
                    break
        action = root_action(tr.n["eta"][n0], tr.n["edge_value_sum"][n0], p["root"],
                             tr.n["child"][n0], tr.n["edge_reward"][n0])
        return action, len(tr.index), calls, trace, missed

    def fill(self, misses):
        """Table 0's misses, then table 1's; fills.table says which table got the rows."""
        for table, rows in ((0, self.q), (1, self.qr)):
            rows.fill([key for key, t in misses if t == table], self.log,
                      0 if rows is self.q else 1)


def solve_search(x, p):
    roots, U = x["roots"].tolist(), x["U"]
    s = Search(p, x)
    out = {f: [] for f in ("action", "explored", "calls", "counters", "scores", "G")}
    for k, root in enumerate(roots):
        s.counts = [0, 0, 0]
        if p["mode"] == "planner":
            while True:  # speculation: again from an empty tree until nothing is missed
                s.tree = Tree(s.task)
                action, explored, calls, _, missed = s.call(root, U[k], k, True)
                if not missed:
                    break
                s.fill(missed)
        else:
            action, explored, calls, trace, _ = s.call(root, U[k], k, False)
            out["scores"].append(trace[0])
            out["G"].append(trace[1])
            out["counters"].append(s.counts)
        for f, v in (("action", action), ("explored", explored), ("calls", calls)):
            out[f].append(v)
    res = {f: np.array(out[f], np.int64) for f in ("action", "explored", "calls")}
    res.update(s.tree.arrays())
    if p["mode"] == "planner":
        return res
    res["counters"] = np.array(out["counters"], np.int64)
    res["trace.scores"], res["trace.G"] = np.array(out["scores"]), np.array(out["G"])
    for name, rows in (("executed", s.executed), ("rollouts", s.rollouts)):
        cols = list(zip(*rows, strict=True)) if rows else [[]] * 6
        for f, col, dtype in zip((*TRANSITION, "call"), cols,
                                 (np.int64, np.int64, np.float64, np.int64, bool, np.int64),
                                 strict=True):
            res[f"{name}.{f}"] = np.array(col, dtype).reshape(
                (-1, s.task.d) if f.endswith("states") else (-1,))
    if any(not x[f"{t}.preloaded"].all() for t in ("q", "qr") if f"{t}.keys" in x):
        res["fills.keys"] = np.array([k for _, b in s.log for k in b], np.int64)
        res["fills.table"] = np.array([t for t, b in s.log for _ in b], np.int64)
        res["fills.batch"] = np.array([i for i, (_, b) in enumerate(s.log) for _ in b], np.int64)
    return res


# --- the I/O loop (as examples/oracle_adapter.py's) -----------------------------------------------
def covered(entry, select):
    def hit(globs):
        return any(fnmatch.fnmatchcase(entry["name"], g) or fnmatch.fnmatchcase(entry["stage"], g)
                   for g in globs.split(","))
    return entry["kind"] == "search" and hit(CASES) and (select is None or hit(select))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("vectors", nargs="?")
    ap.add_argument("--out")
    ap.add_argument("--select", help="comma-separated globs: solve only these cases")
    ap.add_argument("--cases", action="store_true", help="print the cases covered, for --select")
    args = ap.parse_args(argv)
    if args.cases:
        print(CASES)
        return 0
    if not args.vectors or not args.out:
        ap.error("give VECTORS and --out RESULTS")
    src, dst = pathlib.Path(args.vectors), pathlib.Path(args.out)
    manifest = json.loads((src / "manifest.json").read_text())
    entries = []
    for entry in manifest["cases"]:
        if not covered(entry, args.select):
            continue
        x = {f: np.load(src / ref["file"]) for f, ref in entry["inputs"].items()}
        outputs = {}
        for field, arr in solve_search(x, entry["params"]).items():
            rel = f"{entry['name']}/outputs/{field}.npy"
            (dst / rel).parent.mkdir(parents=True, exist_ok=True)
            np.save(dst / rel, arr)
            outputs[field] = {"file": rel}
        entries.append({"name": entry["name"], "outputs": outputs})
    (dst / "manifest.json").write_text(json.dumps({
        "schema": "refdop-oracle", "schema_version": SCHEMA_VERSION, "kind": "results",
        "implementation": "examples/oracle_adapter_search.py", "cases": entries}, indent=1))
    print(f"wrote {len(entries)} cases to {dst}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
