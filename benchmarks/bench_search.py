"""Search benchmarks: the search kernel's throughput, one real DOP call, start-up.

    python benchmarks/bench_search.py            # all three parts
    python benchmarks/bench_search.py --part raw
    python benchmarks/bench_search.py --quick    # small sizes, no cold start-up

1. Kernel throughput: the one search kernel (refdop.search.kernel.search, through
   refdop.search.Search.run) running vanilla-UCT on nav (125 joint actions) from one
   root: depth H = 4, M = 1 uniformly random roll-out of 10 steps per executed step,
   `--descents` descents in one call on a fresh tree. A simulation is one descent
   (H executed steps, each with its expansions, roll-out and backup). It runs jitted
   and, in a subprocess, under NUMBA_DISABLE_JIT=1 (the very same code as plain
   Python), and the ratio is printed, in simulations/s and simulator steps/s.
2. One real DOP search call on nav with the real CNN (H=4, M=3): ms per call, split
   into network forward, rendering, the kernel (simulator, tree, roll-outs) and the
   Python driver around it (Q-row bookkeeping).
3. Start-up: cold JIT compile (empty NUMBA_CACHE_DIR) against a cached start, each in
   a fresh interpreter, numba import included.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from refdop import config as cfg  # noqa: E402
from refdop.search import Search, SearchParams  # noqa: E402
from sims.nav import Nav  # noqa: E402

ROOT_STATE = np.array([0, 5, 10, 15, 12, 3], np.int64)


def raw_once(descents: int, seed: int = 0) -> dict:
    """One vanilla-UCT call of `descents` descents on a fresh tree; timings and counts."""
    c = cfg.Config(H=4, M=1, rollout_cap=10, rollout_eps=0.0, descents=descents)
    search = Search(Nav(), "all", SearchParams.from_config(c), capacity=1 + 4 * descents)
    t0 = time.perf_counter()
    res = search.run(ROOT_STATE, 0.5, np.random.default_rng(seed), rollout="random")
    t = time.perf_counter() - t0
    return dict(run_s=t, sims_per_s=descents / t, steps_per_s=search.sim_calls / t,
                nodes=search.tree.n_nodes, executed=len(res.executed),
                sim_calls=search.sim_calls)


def part_raw(args) -> None:
    if os.environ.get("NUMBA_DISABLE_JIT") == "1":
        print(json.dumps(raw_once(args.py_descents)))
        return
    raw_once(5)  # load the cached kernel
    best = min((raw_once(args.descents, seed) for seed in range(3)), key=lambda d: d["run_s"])
    env = {**os.environ, "NUMBA_DISABLE_JIT": "1"}
    out = subprocess.run([sys.executable, __file__, "--part", "raw", "--py-descents",
                          str(args.py_descents)], env=env, capture_output=True, text=True,
                         check=True)
    py = json.loads(out.stdout.strip().splitlines()[-1])
    print("1. search kernel throughput: vanilla-UCT on nav, 125 actions, H 4, one 10-step "
          "random roll-out per step, one call from one root")
    print(f"   jitted       : {best['sims_per_s']:10,.0f} simulations/s "
          f"{best['steps_per_s']:12,.0f} simulator steps/s  ({args.descents:,} descents in "
          f"{best['run_s'] * 1e3:.1f} ms, {best['nodes']:,} nodes, "
          f"{best['sim_calls']:,} steps)")
    print(f"   NUMBA_DISABLE_JIT=1: {py['sims_per_s']:10,.1f} simulations/s "
          f"{py['steps_per_s']:12,.0f} simulator steps/s  ({args.py_descents:,} descents)")
    print(f"   ratio        : {best['steps_per_s'] / py['steps_per_s']:10.1f} x in simulator "
          f"steps/s ({best['sims_per_s'] / py['sims_per_s']:.0f} x in simulations/s, the "
          "smaller tree expanding more per descent)   (target >= 40 x)")


def part_real(args) -> None:
    from refdop.agent.policy import QPolicy
    from refdop.nn import QNetwork
    from refdop.search import QRows
    from refdop.search import kernel as K

    sim = Nav()
    c = cfg.preset("nav")
    rng = np.random.default_rng(0)
    net = QNetwork(obs_shape=sim.obs_shape, n_actions=sim.n_actions, rng=rng)
    clock = {"net": 0.0, "render": 0.0, "kernel": 0.0}

    def timed(name, fn):
        def run(*a, **k):
            t0 = time.perf_counter()
            try:
                return fn(*a, **k)
            finally:
                clock[name] += time.perf_counter() - t0
        return run

    class TimedNet:
        def q_values(self, obs):
            return timed("net", net.q_values)(obs)

    kernel = K.search
    K.search = timed("kernel", kernel)  # Search.run calls the kernel as K.search
    try:
        live = QPolicy(TimedNet(), sim, observe=timed("render", sim.observe_batch_u8))
        search = Search(sim, "admissible", SearchParams.from_config(c))
        starts = [sim.reset(rng) for _ in range(args.calls + 5)]
        q = QRows(live.q, sim.n_actions, sim)
        for s in starts[:5]:  # warm-up: load the kernel, fill caches
            search.run(s, 0.5, rng, q=q, rollout="q")
        clock.update(net=0.0, render=0.0, kernel=0.0)
        t0 = time.perf_counter()
        for k, s in enumerate(starts[5:]):
            if k % c.T == 0:  # a new iteration: DOP's Q rows start empty (the net changed)
                live.forget()
                q = QRows(live.q, sim.n_actions, sim)
            search.run(s, 0.5, rng, q=q, rollout="q")
        total = (time.perf_counter() - t0) / args.calls
    finally:
        K.search = kernel
    net_t, render_t, kern_t = (clock[k] / args.calls for k in ("net", "render", "kernel"))
    driver_t = total - net_t - render_t - kern_t
    print(f"2. one DOP search call on nav (H=4, M=3, real CNN, Q rows anew every "
          f"{c.T} calls), mean of {args.calls} calls")
    print(f"   total {total * 1e3:.2f} ms = network {net_t * 1e3:.2f} ms + rendering "
          f"{render_t * 1e3:.2f} ms + kernel {kern_t * 1e3:.2f} ms + driver "
          f"{driver_t * 1e3:.2f} ms")
    print(f"   kernel and driver: {(kern_t + driver_t) / total:.0%} of the total "
          "(target < 10%: the network and the pictures dominate)")


_STARTUP = """
import time; t0 = time.perf_counter()
import numpy as np
from refdop import config as cfg
from refdop.search import Search, SearchParams
from sims.nav import Nav
t1 = time.perf_counter()
sim = Nav(); rng = np.random.default_rng(0)
s = Search(sim, 'all', SearchParams.from_config(cfg.Config()))
s.run(sim.reset(rng), 0.5, rng, rollout='tree')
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
    print("3. start-up (fresh interpreter; import refdop + sims, then a first nav search call)")
    for name, (wall, imp, first) in zip(("cold (compile)", "cached", "cached again"), rows,
                                        strict=True):
        print(f"   {name:<15}: {wall:6.2f} s wall  (imports {imp:4.2f} s, first call "
              f"{first:5.2f} s)")
    print(f"   cold / cached : {rows[0][0] / rows[1][0]:.1f} x   (target: cached < 2 s)")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--part", choices=("raw", "real", "startup", "all"), default="all")
    p.add_argument("--descents", type=int, default=2000)
    p.add_argument("--py-descents", type=int, default=20)
    p.add_argument("--calls", type=int, default=50)
    p.add_argument("--quick", action="store_true",
                   help="200 descents, 10 calls, no cold start-up (a few seconds)")
    args = p.parse_args()
    parts = (("raw", part_raw), ("real", part_real), ("startup", part_startup))
    if args.quick:
        args.descents, args.py_descents, args.calls = 200, 5, 10
        parts = parts[:2]
    for part, fn in parts:
        if args.part in (part, "all"):
            fn(args)


if __name__ == "__main__":
    main()
