"""Exact solver cost: table, Q*_gamma and finite-horizon solve of nav and fetch (refdop.exact).

Usage:
    python benchmarks/bench_exact.py [--tasks nav fetch] [--json]

For each task, at the defaults (noise 0.05, gamma 0.8, absorbing, horizon 20): the wall
time of the three parts (after a warm-up that loads the Numba cache), the peak of the
NumPy/Python allocations during a solve (tracemalloc, a second, untimed pass), the bytes
the solution keeps, and the process's peak RSS. Reference: one Bellman sweep of the same
kernel as plain Python (`_backup.py_func`, i.e. NUMBA_DISABLE_JIT=1), timed on a slice of
states and scaled to the whole table, against the jitted sweep: the ratio, and the whole
solve projected in plain Python. Also printed: the mean optimum over Delta, the sweeps
and residual of value iteration, and the states from which no action sequence reaches
the goal. Thread-count variables are set to 1 before NumPy is imported.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import json  # noqa: E402
import time  # noqa: E402
import tracemalloc  # noqa: E402

import numpy as np  # noqa: E402

import sims  # noqa: E402
from refdop import exact  # noqa: E402
from refdop.experiment.memory import fmt, peak_rss  # noqa: E402

GAMMA, TERMINAL, HORIZON = 0.8, "absorbing", 20
PY_ROWS = {"nav": 300, "fetch": 3000}  # states of the plain-Python sweep


def _timed(fn):
    t = time.perf_counter()
    out = fn()
    return out, time.perf_counter() - t


def _solve(sim):
    table, t_table = _timed(lambda: exact._build_transitions(sim))
    (q, sweeps, residual), t_q = _timed(lambda: exact.q_star_values(table, GAMMA, TERMINAL))
    (values, greedy), t_h = _timed(lambda: exact.horizon_values(table, HORIZON))
    return table, (q, sweeps, residual, values, greedy), (t_table, t_q, t_h)


def _sweep_args(table, rows):
    n, A = table.next.shape
    m = len(range(*rows.indices(n)))
    y_end = np.where(table.terminal_next[rows], table.reward[rows] / (1 - GAMMA), 0.0)
    return (table.next[rows], table.reward[rows], table.terminal_next[rows], y_end, GAMMA,
            1 - table.noise, table.noise / A, np.zeros(n), np.zeros((m, A)), np.empty(m),
            np.empty(m, np.int64)), m


def _sweep_seconds(fn, table, rows, repeat: int) -> float:
    """Seconds per state of one Bellman sweep over `rows` with kernel `fn` (best of repeat)."""
    best = np.inf
    for _ in range(repeat):
        args, m = _sweep_args(table, rows)
        _, t = _timed(lambda a=args: fn(*a))
        best = min(best, t / m)
    return best


def _cannot_reach_goal(table) -> int:
    """States with no action sequence to a terminal state (noise-free moves)."""
    reach = table.terminal.copy()
    while True:
        grown = reach | reach[table.next].any(axis=1)
        if np.array_equal(grown, reach):
            return int((~reach).sum())
        reach = grown


def bench(task: str) -> dict:
    sim = sims.make(task)
    exact._backup(*_sweep_args(exact.transitions(sim), slice(0, 2))[0])  # load the JIT cache
    exact.clear_cache()
    table, (q, sweeps, residual, values, greedy), times = _solve(sim)
    n = table.n_states
    jit = _sweep_seconds(exact._backup, table, slice(None), 3)
    py = _sweep_seconds(exact._backup.py_func, table, slice(0, PY_ROWS[task]), 1)
    tracemalloc.start()
    _solve(sim)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    kept = sum(a.nbytes for a in (table.states, table.keys, table.next, table.reward,
                                  table.terminal_next, table.terminal, q, values, greedy))
    reached = np.zeros(n, bool)
    reached[table.next.ravel()] = True
    return dict(task=task, states=n, actions=table.n_actions, table_s=times[0], q_star_s=times[1],
                horizon_s=times[2], total_s=sum(times), sweeps=sweeps, residual=residual,
                mean_optimum=float(values[HORIZON, table.start_index].mean()),
                sweep_jit_ms=jit * n * 1e3, sweep_python_ms=py * n * 1e3, ratio=py / jit,
                python_solve_s=py * n * (sweeps + 1 + HORIZON), peak_alloc=peak,
                kept_bytes=kept, terminal_states=int(table.terminal.sum()),
                never_entered=int((~reached).sum()),
                cannot_reach_goal=_cannot_reach_goal(table))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tasks", nargs="+", default=["nav", "fetch"], choices=["nav", "fetch"])
    ap.add_argument("--json", action="store_true", help="print one JSON line per task")
    args = ap.parse_args()
    for task in args.tasks:
        r = bench(task)
        if args.json:
            print(json.dumps(r))
            continue
        print(f"{task}: {r['states']:,} states x {r['actions']} actions; mean optimum over "
              f"Delta {r['mean_optimum']:.4f} (horizon {HORIZON})")
        print(f"  solve {r['total_s']:.2f} s = table {r['table_s']:.2f} + Q* {r['q_star_s']:.2f}"
              f" ({r['sweeps']} sweeps, residual {r['residual']:.1e}) + V_n {r['horizon_s']:.2f}")
        print(f"  one sweep: jit {r['sweep_jit_ms']:.1f} ms, plain Python "
              f"{r['sweep_python_ms']:.0f} ms (ratio {r['ratio']:.0f}x; the whole solve in "
              f"plain Python ~{r['python_solve_s']:.0f} s)")
        print(f"  memory: peak allocations {fmt(r['peak_alloc'])}, solution keeps "
              f"{fmt(r['kept_bytes'])}")
        print(f"  terminal states {r['terminal_states']}, never entered by a step "
              f"{r['never_entered']}, cannot reach the goal {r['cannot_reach_goal']}")
    rss = peak_rss()
    print(f"process peak RSS {fmt(rss) if rss else 'unknown'}")


if __name__ == "__main__":
    main()
