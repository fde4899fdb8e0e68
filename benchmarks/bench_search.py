"""Search benchmarks: raw tree throughput, one real DOP call, start-up.

    python benchmarks/bench_search.py            # all three parts
    python benchmarks/bench_search.py --part raw

1. Raw tree throughput: vanilla-UCT on nav (125 joint actions), tree depth 4, a
   stub leaf evaluator (0), 10-step uniformly random roll-outs, 10,000
   simulations from one root. A simulation is one classic MCTS descent: UCB
   selection (tree.select_action, Eq. 3) through expanded nodes, one expansion,
   one roll-out, one backup (tree.backup). The loop is jitted here, around the
   same tree kernels that refdop.search uses; it is run jitted and, in a
   subprocess, under NUMBA_DISABLE_JIT=1, and the ratio is printed. The table
   allocation is timed separately.
2. One real DOP search call on nav with the real CNN (H=4, M=3): ms per call,
   split into network forward, simulator + rendering, and tree time.
3. Start-up: cold JIT compile (empty NUMBA_CACHE_DIR) against a cached start,
   each in a fresh interpreter, numba import included.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

import numpy as np
from numba import njit

from refdop.search import tree as T
from sims.nav import _keys_kernel, _step_into

# cache=False: this loop calls kernels of other files, whose edits a cached copy would miss.


@njit(cache=False)
def classic_uct(root_state, n_sims, max_depth, rollout_len, C, gamma, noise, u,
                node_key, node_depth, node_terminal, node_visits, node_value_sum,
                node_terminations, child, eta, edge_value_sum, tt_keys, tt_nodes):
    """n_sims classic UCT simulations of vanilla-UCT on nav; returns the node count."""
    A = child.shape[1]
    cap = node_key.shape[0]
    s = np.empty(6, np.int64)
    s2 = np.empty(6, np.int64)
    p = np.empty(3, np.int64)  # scratch of the nav step
    d = np.empty(3, np.int64)
    r = np.empty(1, np.float64)
    term = np.empty(1, np.bool_)
    key = np.empty(1, np.int64)
    one = np.empty(1, np.int32)
    path_nodes = np.empty(max_depth + 1, np.int32)
    path_actions = np.empty(max_depth, np.int64)
    path_rewards = np.empty(max_depth, np.float64)
    leaf_ret = np.empty(1, np.float64)
    cand = np.ones(A, np.bool_)
    ui = 0
    term[0] = False
    _keys_kernel(root_state.reshape(1, 6), key)
    n_nodes = T.lookup_or_add(key, 0, term, 0, node_key, node_depth, node_terminal,
                              tt_keys, tt_nodes, one)
    for _ in range(n_sims):
        s[:] = root_state
        path_nodes[0] = 0
        h = 0
        done = False
        while h < max_depth and not done and n_nodes < cap:
            n = path_nodes[h]
            a = T.select_action_mean(edge_value_sum[n], eta[n], cand, C, u[ui])
            dist = _step_into(s, a, u[ui + 1], u[ui + 2], noise, A, p, d, s2)
            ui += 3
            r[0] = 1.0 / (1.0 + dist)
            term[0] = dist == 0
            _keys_kernel(s2.reshape(1, 6), key)
            new = child[n, a] == -1
            n_nodes = T.lookup_or_add(key, h + 1, term, n_nodes, node_key, node_depth,
                                      node_terminal, tt_keys, tt_nodes, one)
            child[n, a] = one[0]
            path_actions[h] = a
            path_rewards[h] = r[0]
            h += 1
            path_nodes[h] = one[0]
            s[:] = s2
            done = term[0] or new  # stop at a terminal state or a new leaf
        g, disc = 0.0, 1.0  # roll-out: uniformly random joint actions
        for _k in range(rollout_len):
            if term[0]:
                break
            a = min(int(u[ui] * A), A - 1)
            dist = _step_into(s, a, u[ui + 1], u[ui + 2], noise, A, p, d, s2)
            ui += 3
            r[0] = 1.0 / (1.0 + dist)
            term[0] = dist == 0
            g += disc * r[0]
            disc *= gamma
            s[:] = s2
        leaf_ret[0] = g + disc * 0.0  # the stub evaluator's leaf value
        T.backup(path_nodes, path_actions, path_rewards, h, leaf_ret, gamma, node_visits,
                 node_value_sum, node_terminations, eta, edge_value_sum)
    return n_nodes


def raw_once(n_sims: int, seed: int = 0) -> dict:
    """Allocate, then run n_sims simulations; return timings and counts."""
    t0 = time.perf_counter()
    tree = T.Tree(125, capacity=n_sims + 2)
    t_alloc = time.perf_counter() - t0
    u = np.random.default_rng(seed).random(n_sims * 45)  # >= 4 * 3 + 10 * 3 per sim
    root = np.array([0, 5, 10, 15, 12, 3], np.int64)
    args = (tree.node_key, tree.node_depth, tree.node_terminal, tree.node_visits,
            tree.node_value_sum, tree.node_terminations, tree.child, tree.eta,
            tree.edge_value_sum, tree.tt_keys, tree.tt_nodes)
    t0 = time.perf_counter()
    n = classic_uct(root, n_sims, 4, 10, 0.7, 0.8, 0.05, u, *args)
    t_run = time.perf_counter() - t0
    return dict(alloc_s=t_alloc, run_s=t_run, nodes=int(n), sims_per_s=n_sims / t_run,
                root_visits=int(tree.node_visits[0]))


def part_raw(args) -> None:
    if os.environ.get("NUMBA_DISABLE_JIT") == "1":
        print(json.dumps(raw_once(args.py_sims)))
        return
    raw_once(200)  # compile
    best = min((raw_once(args.sims, seed) for seed in range(3)), key=lambda d: d["run_s"])
    env = {**os.environ, "NUMBA_DISABLE_JIT": "1"}
    out = subprocess.run([sys.executable, __file__, "--part", "raw", "--py-sims",
                          str(args.py_sims)], env=env, capture_output=True, text=True,
                         check=True)
    py = json.loads(out.stdout.strip().splitlines()[-1])
    print("1. raw tree throughput: vanilla-UCT on nav, 125 actions, depth 4, stub evaluator,"
          " 10-step random roll-outs")
    print(f"   jitted       : {best['sims_per_s']:12,.0f} simulations/s  ({args.sims:,} sims in "
          f"{best['run_s'] * 1e3:.1f} ms, {best['nodes']:,} nodes; root visits "
          f"{best['root_visits']:,})")
    print(f"   pure Python  : {py['sims_per_s']:12,.0f} simulations/s  ({args.py_sims:,} sims, "
          "NUMBA_DISABLE_JIT=1)")
    print(f"   ratio        : {best['sims_per_s'] / py['sims_per_s']:12.1f} x   (target >= 40 x; "
          "target >= 1,000,000 sims/s)")
    print(f"   table allocation: {best['alloc_s'] * 1e3:.1f} ms for {args.sims + 2:,} nodes x 125 "
          "actions (not included above)")


def part_real(args) -> None:
    from refdop import config as cfg
    from refdop.agent.policy import EpsilonGreedy, QPolicy
    from refdop.nn import QNetwork
    from refdop.search import Search, SearchParams
    from sims.nav import Nav

    sim = Nav()
    c = cfg.preset("nav")
    rng = np.random.default_rng(0)
    net = QNetwork(obs_shape=sim.obs_shape, n_actions=sim.n_actions, rng=rng)
    clock = {"net": 0.0, "sim": 0.0}

    class Timed:  # wraps the simulator and the network to split the time
        def __init__(self, inner):
            self.inner = inner

        def __getattr__(self, name):
            attr = getattr(self.inner, name)
            if name in ("step", "step_batch", "observe_batch_u8", "observe_u8", "reset", "keys"):
                def timed(*a, **k):
                    t0 = time.perf_counter()
                    try:
                        return attr(*a, **k)
                    finally:
                        clock["sim"] += time.perf_counter() - t0
                return timed
            return attr

    class TimedNet:
        def __init__(self, inner):
            self.inner = inner

        def q_values(self, obs):
            t0 = time.perf_counter()
            try:
                return self.inner.q_values(obs)
            finally:
                clock["net"] += time.perf_counter() - t0

    tsim = Timed(sim)
    live = QPolicy(TimedNet(net), tsim)
    roll = EpsilonGreedy(QPolicy(TimedNet(net), tsim), c.rollout_eps, sim.n_actions)
    search = Search(tsim, "admissible", SearchParams.from_config(c))
    starts = [sim.reset(rng) for _ in range(args.calls + 5)]
    for s in starts[:5]:  # warm-up: compile, fill caches
        search.run(s, 0.5, rng, q_fn=live.q, rollout_policy=roll.act)
    clock.update(net=0.0, sim=0.0)
    t0 = time.perf_counter()
    for k, s in enumerate(starts[5:]):
        if k % c.T == 0:  # a new iteration: DOP's Q cache starts empty (the net has changed)
            live.forget()
            roll.policy.forget()
        search.run(s, 0.5, rng, q_fn=live.q, rollout_policy=roll.act)
    total = (time.perf_counter() - t0) / args.calls
    net_t, sim_t = clock["net"] / args.calls, clock["sim"] / args.calls
    tree_t = total - net_t - sim_t
    print(f"2. one DOP search call on nav (H=4, M=3, real CNN), mean of {args.calls} calls")
    print(f"   total {total * 1e3:.2f} ms = network {net_t * 1e3:.2f} ms + simulator and render "
          f"{sim_t * 1e3:.2f} ms + tree {tree_t * 1e3:.2f} ms ({tree_t / total:.0%} of the "
          "total; target < 10%)")


_STARTUP = """
import time; t0 = time.perf_counter()
import numpy as np
from refdop import config as cfg
from refdop.search import Search, SearchParams
from refdop.agent.policy import EpsilonGreedy, TreePolicy
from sims.nav import Nav
t1 = time.perf_counter()
sim = Nav(); rng = np.random.default_rng(0)
s = Search(sim, 'all', SearchParams.from_config(cfg.Config()))
s.run(sim.reset(rng), 0.5, rng, rollout_policy=EpsilonGreedy(TreePolicy(s), 0.1, 125).act)
t2 = time.perf_counter()
print(t1 - t0, t2 - t1)
"""


def part_startup(args) -> None:
    with tempfile.TemporaryDirectory() as cache:
        env = {**os.environ, "NUMBA_CACHE_DIR": cache}
        rows = []
        for _ in range(3):  # cold, then cached twice
            t0 = time.perf_counter()
            out = subprocess.run([sys.executable, "-c", _STARTUP], env=env, check=True,
                                 capture_output=True, text=True)
            wall = time.perf_counter() - t0
            imp, first = map(float, out.stdout.split())
            rows.append((wall, imp, first))
    print("3. start-up (fresh interpreter; import refdop + sims, then a first search call)")
    for name, (wall, imp, first) in zip(("cold (compile)", "cached", "cached again"), rows,
                                        strict=True):
        print(f"   {name:<15}: {wall:5.2f} s wall  (imports {imp:4.2f} s, first call "
              f"{first:4.2f} s)")
    print(f"   cold / cached : {rows[0][0] / rows[1][0]:.1f} x   (target: cached < 2 s)")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--part", choices=("raw", "real", "startup", "all"), default="all")
    p.add_argument("--sims", type=int, default=10_000)
    p.add_argument("--py-sims", type=int, default=1_000)
    p.add_argument("--calls", type=int, default=50)
    args = p.parse_args()
    for part, fn in (("raw", part_raw), ("real", part_real), ("startup", part_startup)):
        if args.part in (part, "all"):
            fn(args)


if __name__ == "__main__":
    main()
