"""The paper's figure for one task (Fig. 3-5): rewards and explored states per iteration.

(a) Rewards: the mean cumulative evaluation reward over seeds as a dotted line,
    with a band of +- one standard deviation over seeds: the algorithm acting as a
    planner when the planner evaluation ran (the paper's reading), and its greedy
    policy as a thin solid line; reference planners dashed, the random policy grey
    dashes, the exact optimum (where it is known) a black line.
(b) States: per iteration one bar per algorithm. Its height is the total number
    of explored states so far; its top, in grey, the states new in iteration i.
"""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")  # files only: no display on a server or in CI
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from refdop import algorithms  # noqa: E402


def _num(x) -> float:
    return float(x) if isinstance(x, (int, float)) else np.nan


def summarise(runs: list[list[dict]]) -> dict[str, np.ndarray]:
    """Per-iteration statistics over seeds. runs[seed][iteration-1] is a metrics dict.

    Returns arrays [I]: reward_mean, reward_std (over seeds), states_mean, new_mean; and
    the random policy's and the exact optimum's rewards (floor, optimum; NaN if unknown).
    Only the iterations every seed has finished are kept.
    """
    n = min(len(r) for r in runs)
    reward = np.array([[r[i]["reward"] for i in range(n)] for r in runs])
    states = np.array([[r[i]["states_explored"] for i in range(n)] for r in runs], float)
    new = np.array([[r[i]["states_new"] for i in range(n)] for r in runs], float)
    floor = np.mean([r[0].get("random_policy_reward", np.nan) for r in runs])
    optimum = np.mean([_num(r[0].get("optimal_reward")) for r in runs])
    policy = np.array([[r[i].get("policy_reward") for i in range(n)] for r in runs], float)
    planner = all(r[i].get("planner_reward") is not None for r in runs for i in range(n))
    return dict(reward_mean=reward.mean(0), reward_std=reward.std(0),
                states_mean=states.mean(0), new_mean=new.mean(0), floor=floor, optimum=optimum,
                policy_mean=policy.mean(0), planner=planner)


def make_figure(task: str, by_algo: dict[str, list[list[dict]]], path: str) -> None:
    """Write the two-panel figure for `task` to `path` (PNG)."""
    fig, (ax_r, ax_s) = plt.subplots(2, 1, figsize=(7.0, 7.0), sharex=True)
    algos = list(by_algo)
    searchers = [a for a in algos if algorithms.get(a).role == "paper"]  # they explore
    width = 0.8 / max(1, len(searchers))
    n_seeds = max(len(v) for v in by_algo.values())
    thin = False
    for k, algo in enumerate(algos):
        s = summarise(by_algo[algo])
        it = np.arange(1, len(s["reward_mean"]) + 1)
        colour = algorithms.colour(algo, k)
        label = algorithms.label(algo)
        paper = algo in searchers
        ax_r.plot(it, s["reward_mean"], ":" if paper else "--", marker="o", ms=3,
                  color=colour, label=label)
        ax_r.fill_between(it, s["reward_mean"] - s["reward_std"],
                          s["reward_mean"] + s["reward_std"], color=colour, alpha=0.2, lw=0)
        if paper and s["planner"] and np.isfinite(s["policy_mean"]).all():
            ax_r.plot(it, s["policy_mean"], "-", lw=0.8, color=colour, alpha=0.8)
            thin = True
        if not paper:
            continue
        j = searchers.index(algo)
        x = it + (j - (len(searchers) - 1) / 2) * width
        old = s["states_mean"] - s["new_mean"]
        ax_s.bar(x, old, width, color=colour, label=label)
        ax_s.bar(x, s["new_mean"], width, bottom=old, color="0.6",
                 label="new in iteration i" if algo == searchers[-1] else None)
    if thin:
        ax_r.plot([], [], "-", lw=0.8, color="0.3", label="thin: greedy policy")
    floors = [summarise(v)["floor"] for v in by_algo.values()]
    if np.isfinite(floors).all():
        ax_r.axhline(float(np.mean(floors)), color="0.4", ls="--", lw=1,
                     label="random policy")
    optima = [summarise(v)["optimum"] for v in by_algo.values()]
    if np.isfinite(optima).all():
        ax_r.axhline(float(np.mean(optima)), color="k", lw=1, label="optimum (exact)")
    ax_r.set_ylabel("cumulative reward")
    kind = "planner" if all(summarise(v)["planner"] for v in by_algo.values()) else "policy"
    ax_r.set_title(f"(a) Rewards: {task}, {kind} (dotted, mean +- std over {n_seeds} seed(s))")
    ax_r.legend(loc="lower right", fontsize=8)
    ax_r.grid(alpha=0.3)
    ax_s.set_ylabel("explored states")
    ax_s.set_xlabel("iteration i")
    ax_s.set_title("(b) States: total explored; grey = new in iteration i")
    if ax_s.get_legend_handles_labels()[0]:  # references alone draw no bars
        ax_s.legend(loc="upper left", fontsize=8)
    ax_s.grid(alpha=0.3, axis="y")
    ax_s.set_xticks(np.arange(1, max(len(summarise(v)["reward_mean"])
                                     for v in by_algo.values()) + 1))
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
