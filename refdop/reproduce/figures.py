"""The paper's two figures per task (Fig. 3-5), one algorithm colour everywhere.

    figures/{task}_rewards.png   mean planner reward per iteration, a +- 1 std band over
                                 seeds, the greedy policy's reward as a thin line of the
                                 same colour, and the random policy's as a grey dashes
    figures/{task}_states.png    per iteration one bar per algorithm: cumulative explored
                                 states, with iteration i's new states stacked in grey
    figures/{task}_budget.png    the last iteration's planner reward against simulator calls
                                 and against explored states per decision, one curve per
                                 algorithm over its budgets (descents per decision), the
                                 exact optimum as a black line where it is known

Reference planners and diagnostics (the registry's roles other than 'paper') are drawn
dashed, so that they never read as one of the paper's algorithms.

Colours and labels come from the algorithm registry (refdop.algorithms).
"""

from __future__ import annotations

import os

import matplotlib

matplotlib.use("Agg")  # files only: no display on a server or in CI
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.lines import Line2D  # noqa: E402
from matplotlib.patches import Patch  # noqa: E402

from refdop import algorithms  # noqa: E402
from refdop.reproduce.stats import Series  # noqa: E402

STYLE = {"font.size": 13, "axes.titlesize": 14, "axes.labelsize": 13, "legend.fontsize": 11,
         "xtick.labelsize": 12, "ytick.labelsize": 12}
NEW_GREY = "0.65"


def _save(fig, path: str) -> None:
    """The PNG through refdop's one writer (atomic; never through a link, never over a
    device), rather than matplotlib's open(path)."""
    import io

    from refdop.storage.files import write_atomic

    buf = io.BytesIO()
    fig.savefig(buf, dpi=120, format="png")
    write_atomic(path, buf.getvalue())


def _finite(a: np.ndarray) -> bool:
    return bool(np.isfinite(a).any())


def _dashes(algo: str) -> str:
    return "-" if algorithms.get(algo).role == "paper" else "--"


def _optimum(runs: list[Series]) -> float | None:
    values = [np.nanmean(s.data["optimum"]) for s in runs if _finite(s.data["optimum"])]
    return float(np.mean(values)) if values else None


def rewards_figure(task: str, runs: list[Series], path: str) -> None:
    with plt.rc_context(STYLE):
        fig, ax = plt.subplots(figsize=(9, 5.5))
        n_seeds = max(s.n for s in runs)
        handles = []
        for k, s in enumerate(runs):
            colour, label = algorithms.colour(s.algo, k), algorithms.label(s.algo)
            it = np.arange(1, s.iterations + 1)
            mean, std = s.mean("reward"), s.std("reward")
            (h,) = ax.plot(it, mean, _dashes(s.algo), marker="o", lw=2.2, ms=5, color=colour,
                           label=label)
            handles.append(h)
            ax.fill_between(it, mean - std, mean + std, color=colour, alpha=0.18, lw=0)
            policy = s.mean("policy")
            if _finite(policy) and not np.allclose(policy, mean, equal_nan=True):
                ax.plot(it, policy, "-", lw=0.9, color=colour, alpha=0.9)
        floors = [np.nanmean(s.data["floor"]) for s in runs if _finite(s.data["floor"])]
        if floors:
            ax.axhline(float(np.mean(floors)), color="0.45", ls="--", lw=1.2)
            handles.append(Line2D([], [], color="0.45", ls="--", lw=1.2, label="random policy"))
        best = _optimum(runs)
        if best is not None:
            ax.axhline(best, color="k", lw=1.2)
            handles.append(Line2D([], [], color="k", lw=1.2, label="optimum (exact)"))
        handles.append(Line2D([], [], color="0.2", lw=0.9, label="thin: greedy policy"))
        ax.set_xlabel("iteration i")
        ax.set_ylabel("cumulative reward")
        ax.set_title(f"{task}: planner reward, mean ± std over {n_seeds} seed(s)")
        ax.set_xticks(np.arange(1, max(s.iterations for s in runs) + 1))
        ax.grid(alpha=0.3)
        ax.legend(handles=handles, loc="best", framealpha=0.9)
        fig.tight_layout()
        _save(fig, path)
        plt.close(fig)


def states_figure(task: str, runs: list[Series], path: str) -> None:
    with plt.rc_context(STYLE):
        fig, ax = plt.subplots(figsize=(9, 5.5))
        width = 0.8 / max(1, len(runs))
        for k, s in enumerate(runs):
            colour, label = algorithms.colour(s.algo, k), algorithms.label(s.algo)
            it = np.arange(1, s.iterations + 1)
            total, new = np.nan_to_num(s.mean("states")), np.nan_to_num(s.mean("new"))
            x = it + (k - (len(runs) - 1) / 2) * width
            ax.bar(x, total - new, width, color=colour, label=label)
            # The grey top keeps an edge of the algorithm's colour: at iteration 1 every
            # state is new, and the bar must still say whose it is.
            ax.bar(x, new, width, bottom=total - new, color=NEW_GREY, edgecolor=colour,
                   linewidth=1.5)
        ax.set_xlabel("iteration i")
        ax.set_ylabel("explored states (cumulative)")
        ax.set_title(f"{task}: explored states, mean over seeds; grey = new in iteration i")
        ax.set_xticks(np.arange(1, max(s.iterations for s in runs) + 1))
        ax.grid(alpha=0.3, axis="y")
        handles, _ = ax.get_legend_handles_labels()
        handles.append(Patch(facecolor=NEW_GREY, edgecolor="0.3", label="new in iteration i"))
        ax.legend(handles=handles, loc="upper left", framealpha=0.9)
        fig.tight_layout()
        _save(fig, path)
        plt.close(fig)


def budget_figure(task: str, runs: list[Series], path: str) -> bool:
    """The budget curves (module docstring); False, and no file, when no run has one."""
    curves = [s for s in runs if s.budget]
    if not curves:
        return False
    with plt.rc_context(STYLE):
        fig, axes = plt.subplots(1, 2, figsize=(13, 5.5), sharey=True)
        for ax, x_name, x_label in ((axes[0], "sim_calls", "simulator calls per decision"),
                                    (axes[1], "states", "explored states per decision")):
            for k, s in enumerate(curves):
                budgets = sorted(s.budget)
                x = [np.nanmean(s.budget[d][x_name]) for d in budgets]
                y = [np.nanmean(s.budget[d]["reward"]) for d in budgets]
                ax.plot(x, y, _dashes(s.algo), marker="o", lw=2, ms=5,
                        color=algorithms.colour(s.algo, k), label=algorithms.label(s.algo))
            best = _optimum(runs)
            if best is not None:
                ax.axhline(best, color="k", lw=1.2, label="optimum (exact)")
            ax.set_xscale("symlog", linthresh=1.0)  # log, with room for 0 (no search)
            ax.set_xlim(left=0)
            ax.set_xlabel(x_label + " (log; 0 = no search)")
            ax.grid(alpha=0.3)
        axes[0].set_ylabel("planner reward, last iteration")
        n_seeds = max(s.n for s in curves)
        fig.suptitle(f"{task}: planner reward against its budget (descents per decision), "
                     f"mean over {n_seeds} seed(s)")
        axes[1].legend(loc="best", framealpha=0.9)
        fig.tight_layout()
        _save(fig, path)
        plt.close(fig)
    return True


def task_figures(task: str, runs: list[Series], folder: str) -> tuple[str, ...]:
    """Write the figures of `task` into `folder`; returns their paths."""
    rewards = os.path.join(folder, f"{task}_rewards.png")
    states = os.path.join(folder, f"{task}_states.png")
    budget = os.path.join(folder, f"{task}_budget.png")
    rewards_figure(task, runs, rewards)
    states_figure(task, runs, states)
    return (rewards, states) + ((budget,) if budget_figure(task, runs, budget) else ())
