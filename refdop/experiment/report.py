"""What a sweep prints: the per-iteration table and the closing summary.

Every number is a mean over the seeds that have finished the iteration; the table
prints one row per (algorithm, iteration), the summary one line per algorithm.
"""

from __future__ import annotations

import numpy as np

from refdop import algorithms


def header() -> str:
    return (f"{'algo':>11}  {'iter':>4}  {'reward (mean ± std)':>15}  {'success':>6}  "
            f"{'policy':>6}  {'states explored (new)':>18}  {'st/dec':>6}  {'dataset':>7}  "
            f"{'sec':>6}")


def _mean(recs: list[dict], key: str) -> float | None:
    vals = [m.get(key) for m in recs]
    return None if any(v is None for v in vals) else float(np.mean(vals))


def row(algo: str, i: int, recs: list[dict], secs: float) -> str:
    """One table row: iteration i of `algo`, recs = that iteration's metrics per seed.

    reward and success are the headline evaluation (the planner's when it ran), policy
    the greedy policy's reward, st/dec the planner's explored states per decision.
    """
    r = np.array([m["reward"] for m in recs])
    states = np.array([m["states_explored"] for m in recs])
    new = np.array([m["states_new"] for m in recs])
    data, pol, per = _mean(recs, "dataset"), _mean(recs, "policy_reward"), \
        _mean(recs, "planner_states")
    ds = f"{data:7.0f}" if data is not None else "      -"
    pol_s = f"{pol:6.2f}" if pol is not None else "     -"
    per_s = f"{per:6.0f}" if per is not None else "     -"
    return (f"{algorithms.label(algo):>11}  {i:>4}  {r.mean():7.2f} ± {r.std():5.2f}  "
            f"{np.mean([m['success'] for m in recs]):6.0%}  {pol_s}  {states.mean():8.0f} "
            f"(+{new.mean():6.0f})  {per_s}  {ds}  {secs:6.1f}")


def summary(task: str, algos: list[str], seeds: list[int], metrics: dict, config,
            results_path: str, figure_path: str) -> str:
    """The closing lines: final reward and states per algorithm, the random floor, and
    DOP's saving in explored states against vanilla-UCT. metrics[algo][seed] lists the
    per-iteration metric dicts."""
    lines = ["", f"Summary ({task}, after {config.iterations} iterations, "
                 f"mean over {len(seeds)} seed(s)):"]
    final = {}
    for a in algos:
        last = [metrics[a][s][-1] for s in seeds]
        r = np.array([m["reward"] for m in last])
        st = np.mean([m["states_explored"] for m in last])
        final[a] = st
        pol = _mean(last, "policy_reward")
        kind = "planner" if last[0].get("planner_reward") is not None else "policy"
        extra = f"; greedy policy {pol:.2f}" if kind == "planner" and pol is not None else ""
        lines.append(f"  {algorithms.label(a):>11}: cumulative reward {r.mean():.2f} ± "
                     f"{r.std():.2f} as a {kind} (max {config.eval_horizon}){extra}, goal "
                     f"reached in {np.mean([m['success'] for m in last]):.0%} of evaluation "
                     f"episodes, {st:.0f} states explored")
    first = metrics[algos[0]][seeds[0]][0]
    if "random_policy_reward" in first:
        floor = np.mean([metrics[algos[0]][s][0]["random_policy_reward"] for s in seeds])
        lines.append(f"  {'random':>11}: cumulative reward {floor:.2f} for a uniformly random "
                     "policy on the same evaluation episodes")
    if len(algos) == 1:
        paper = ",".join(algorithms.paper_algos(task))
        lines.append(f"  Compare with the algorithms of the paper's figure for {task}: "
                     f"--algo {paper}")
    lines.append(f"  Results: {results_path}\n  Figure:  {figure_path}")
    return "\n".join(lines)
