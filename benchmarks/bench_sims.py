"""Simulator speed: steps/s and observe calls/s for nav, fetch and handover.

Usage:
    python benchmarks/bench_sims.py [--tasks nav fetch handover] [--seconds 1.0] [--json]
    python benchmarks/bench_sims.py --quick      # 0.2 s per figure

Everything runs on one thread, pinned to one CPU: the thread-count variables
below are set before NumPy and Numba are imported. Every simulator's model is its
jitted kernels (sims.base), so the step measurements are repeated in a subprocess
under NUMBA_DISABLE_JIT=1 (the same kernels as plain Python) and printed side by
side with the ratio. Measured:

- step_batch: `sim.step_batch` on K random (state, action) pairs, one call per batch
  (the inner loop runs in Numba, each simulator's step inlined);
- step: single `sim.step` calls along a random-action trajectory (reset at terminals):
  one kernel call from Python each, the cost a Python caller pays;
- observe_u8: one call per state, over 256 states from such a trajectory;
- handover only, contact: the kernel's "a closed hand touching the ball takes it"
  decisions per second (sims.handover_model.touches, in a jitted loop) beside
  pymunk's query of the same rule (sims.handover_physics.BallContact, the reference
  tests/test_handover.py holds the kernel to).

Targets: nav step_batch >= 1,000,000 steps/s and observe < 50 us; fetch
step >= 100,000 steps/s and observe < 100 us; handover step >= 20,000 steps/s and
observe < 100 us.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import json  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402
from numba import njit  # noqa: E402

import sims  # noqa: E402
from sims.handover_model import touches  # noqa: E402
from sims.handover_physics import BallContact  # noqa: E402

BATCH = 100_000
#: (measure, bound, "min" or "max") per task: the issue's targets
TARGETS = {("nav", "step_batch"): (1e6, "min"), ("nav", "observe_us"): (50.0, "max"),
           ("fetch", "step"): (1e5, "min"), ("fetch", "observe_us"): (100.0, "max"),
           ("handover", "step"): (2e4, "min"), ("handover", "observe_us"): (100.0, "max")}


def _rate(fn, seconds: float) -> float:
    """Calls of fn() per second (fn returns how many operations it did), after a warm-up."""
    fn()
    done, t0 = 0, time.perf_counter()
    while True:
        done += fn()
        elapsed = time.perf_counter() - t0
        if elapsed >= seconds:
            return done / elapsed


def _trajectory(sim, rng, n: int) -> tuple[np.ndarray, np.ndarray]:
    """n states of a random-action trajectory (reset at terminals) and n random actions."""
    s = sim.reset(rng)
    states, actions = [], rng.integers(0, sim.n_actions, n)
    for a in actions:
        states.append(s)
        s, _, t = sim.step(s, int(a), rng)
        if t:
            s = sim.reset(rng)
    return np.stack(states), actions


def measure(task: str, seconds: float, with_observe: bool = True,
            batch: int | None = None) -> dict[str, float]:
    """steps/s (batched and single) and observe calls/s of one task."""
    sim = sims.make(task)
    rng = np.random.default_rng(0)
    states, actions = _trajectory(sim, rng, 256)
    out: dict[str, float] = {}
    k = batch or BATCH
    idx = rng.integers(0, len(states), k)
    bs, ba = states[idx], rng.integers(0, sim.n_actions, k)
    out["step_batch"] = _rate(lambda: len(sim.step_batch(bs, ba, rng)[1]), seconds)
    out["batch"] = float(k)
    state = [states[0]]

    def single(n=1000):
        s = state[0]
        for a in rng.integers(0, sim.n_actions, n):
            s, _, t = sim.step(s, int(a), rng)
            if t:
                s = sim.reset(rng)
        state[0] = s
        return n

    out["step"] = _rate(single, seconds)
    if with_observe:
        def observe():
            for s in states:
                sim.observe_u8(s)
            return len(states)
        out["observe"] = _rate(observe, seconds)
        out["observe_us"] = 1e6 / out["observe"]
    if task == "handover" and with_observe:
        out.update(contact_rates(sim, states, seconds))
    return out


@njit(cache=True)
def _touch_loop(c, balls, layers, hands, hand_layers, closed, out):
    """touches() on every row: balls/hands float64 [K, 2], layers int64 [K]."""
    n = 0
    for k in range(balls.shape[0]):
        out[k] = touches(c, balls[k], layers[k], hands[k], hand_layers[k], closed[k])
        n += out[k]
    return n


def contact_rates(sim, states, seconds: float) -> dict[str, float]:
    """Contact decisions per second: the kernel's, in a jitted loop, and pymunk's query,
    on the hands and ball of the trajectory's states (both hands, open or closed)."""
    w = sim.worlds(states)
    balls = np.array([x["ball"][:2] for x in w for _ in range(2)])
    hands = np.array([h[:2] for x in w for h in x["hands"]])
    layers = np.repeat(states[:, 17], 2)
    hand_layers = states[:, [7, 10]].reshape(-1)
    closed = (states[:, [11, 12]] == 0).reshape(-1)
    out = np.empty(len(balls), np.bool_)
    c = sim.jit_kernels()
    contact = BallContact()

    def pymunk_calls():
        for x, s in zip(w, states.tolist(), strict=True):
            contact.closed_touching(x["ball"][:2], s[17], [h[:2] for h in x["hands"]],
                                    (s[7], s[10]), (s[11] == 0, s[12] == 0))
        return 2 * len(w)

    big = [np.repeat(a, 200, axis=0) for a in (balls, layers, hands, hand_layers, closed)]
    big_out = np.empty(len(big[0]), np.bool_)
    _touch_loop(c, balls, layers, hands, hand_layers, closed, out)
    kernel = _rate(lambda: (_touch_loop(c, *big, big_out), len(big_out))[1], seconds)
    return {"contact_kernel": kernel, "contact_pymunk": _rate(pymunk_calls, seconds)}


def _nojit(tasks: list[str], seconds: float) -> dict[str, dict[str, float]]:
    """The step measurements of `tasks` in a subprocess under NUMBA_DISABLE_JIT=1."""
    env = dict(os.environ, NUMBA_DISABLE_JIT="1")
    cmd = [sys.executable, __file__, "--worker", "--json", "--seconds", str(seconds),
           "--tasks", *tasks]
    res = subprocess.run(cmd, env=env, capture_output=True, text=True, check=True)
    return json.loads(res.stdout)


def _fmt(v: float | None, unit: str) -> str:
    return "-" if v is None else f"{v:,.0f} {unit}" if unit != "us" else f"{v:.1f} us"


def _check(task: str, name: str, v: float) -> str:
    if (task, name) not in TARGETS:
        return ""
    bound, kind = TARGETS[(task, name)]
    ok = v >= bound if kind == "min" else v <= bound
    return f"{'ok ' if ok else 'LOW'} ({'>=' if kind == 'min' else '<'} {bound:,.0f})"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--tasks", nargs="+", default=["nav", "fetch", "handover"],
                        choices=sorted(sims.TASKS))
    parser.add_argument("--seconds", type=float, default=1.0)
    parser.add_argument("--json", action="store_true", help="print the numbers as JSON")
    parser.add_argument("--quick", action="store_true", help="0.2 s per figure")
    parser.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.quick:
        args.seconds = 0.2
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})
    if args.worker:  # the NUMBA_DISABLE_JIT=1 side: steps only, smaller batches
        res = {t: measure(t, args.seconds, with_observe=False, batch=10_000) for t in args.tasks}
        print(json.dumps(res))
        return 0
    jit = {t: measure(t, args.seconds) for t in args.tasks}
    plain = _nojit(args.tasks, args.seconds)
    if args.json:
        print(json.dumps({"jit": jit, "nojit": plain}))
        return 0
    import numba

    print(f"refdop simulators, 1 thread on CPU {min(os.sched_getaffinity(0))} "
          f"(numpy {np.__version__}, numba {numba.__version__}), {args.seconds:g} s each")
    print(f"{'task':<9} {'measure':<34} {'jitted':>18} {'NUMBA_DISABLE_JIT=1':>20} "
          f"{'ratio':>6}  target")
    for t in args.tasks:
        rows = [("step_batch", f"step_batch (K={int(jit[t].get('batch', 0)):,})", "steps/s"),
                ("step", "step (single calls)", "steps/s"),
                ("observe", "observe_u8", "calls/s"), ("observe_us", "  per observe", "us")]
        for name, label, unit in rows:
            if name not in jit[t]:
                continue
            v, p = jit[t][name], plain.get(t, {}).get(name)
            ratio = f"{v / p:,.0f}x" if p else ""
            label = (f"step_batch (K={int(jit[t]['batch']):,} / {int(plain[t]['batch']):,})"
                     if name == "step_batch" and p else label)
            print(f"{t:<9} {label:<34} {_fmt(v, unit):>18} {_fmt(p, unit):>20} {ratio:>6}  "
                  f"{_check(t, name, v)}")
    if "contact_kernel" in jit.get("handover", {}):
        k, p = jit["handover"]["contact_kernel"], jit["handover"]["contact_pymunk"]
        print(f"{'handover':<9} {'contact: kernel / pymunk query':<34} "
              f"{_fmt(k, 'calls/s'):>18} {_fmt(p, 'calls/s'):>20} {k / p:5,.0f}x  "
              "(reference: pymunk)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
