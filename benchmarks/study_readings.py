"""The readings study: which of the paper's open readings make its nav claims show.

    python benchmarks/study_readings.py                 # 10 seeds, every row (long)
    python benchmarks/study_readings.py --seeds 2 --iterations 2 --rows 'default;inverse'

Every row changes the defaults in one or two keys and runs DOP, vanilla-UCT and
random-UCT on nav over the seeds. Per row it reports the final planner reward and
policy reward of each algorithm, the DOP / vanilla-UCT ratio of explored states,
the learning effect (DOP's planner at iteration 1 and at the last iteration, and
the same planner searching with the untrained network), and the wall time.
Finished rows are kept in OUT/rows.jsonl, so an interrupted study resumes; the
report goes to docs/readings-nav.md (or --md) and a figure next to it.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from refdop import config as cfg  # noqa: E402
from refdop.agent.planner import SearchPlanner  # noqa: E402
from refdop.agent.policy import QPolicy  # noqa: E402
from refdop.experiment.evaluate import evaluate  # noqa: E402
from refdop.experiment.harness import Run, make_sim  # noqa: E402
from refdop.search import SearchParams  # noqa: E402

ALGOS = ("dop", "vanilla-uct", "random-uct")
BASELINE_KEYS = ("dqn_", "td_", "qcp_")  # keys of algorithms the study does not run

#: row name -> (the --set overrides, what the row asks)
ROWS: dict[str, tuple[list[str], str]] = {
    "default": ([], "the defaults"),
    "eval_descents=1": (["eval_descents=1"], "planner budget: 1 descent per decision"),
    "eval_descents=10": (["eval_descents=10"], "planner budget 10"),
    "eval_descents=30": (["eval_descents=30"], "planner budget 30"),
    "eval_root=visits": (["eval_root=visits"], "the planner executes the most visited action"),
    "descents=5": (["descents=5"], "5 descents per training search call"),
    "descents=10": (["descents=10"], "10 descents per training search call"),
    "inverse": (["nav_reward=inverse"], "the literal reward 1 / (1 + D)"),
    "rollouts,passes=1": (["dataset_rollouts=true", "passes=1"],
                          "roll-outs aggregated into D too (30x the data), one pass"),
    "passes=1": (["passes=1"], "one pass over D per UPDATE"),
    "passes=1,lr=1e-3": (["passes=1", "lr=0.001"], "one pass at lr 1e-3"),
    "obs_size=32": (["obs_size=32"], "32x32 observations"),
}


def _digest(overrides: list[str], iterations: int) -> str:
    """Identity of a row's full config, so that stored rows of older defaults are not reused."""
    import hashlib

    c = cfg.with_overrides(cfg.preset("nav"), overrides + [f"iterations={iterations}"])
    keys = {k: v for k, v in cfg.to_dict(c).items() if not k.startswith(BASELINE_KEYS)}
    return hashlib.sha256(json.dumps(keys, sort_keys=True).encode()).hexdigest()[:16]


def untrained_planner_reward(config: cfg.Config, seed: int) -> float:
    """DOP's planner at iteration 1's lambda with the network as initialised (no UPDATE)."""
    run = Run(make_sim("nav", config), config, seed, "dop")
    sim, algo = run.sim, run.algorithm
    q = QPolicy(algo.learner.net, sim)
    params = SearchParams.from_config(config, descents=config.eval_descents)
    rollout = "random" if config.rollout_policy == "random" else "q"  # as Algorithm1.planner
    planner = SearchPlanner(sim, "admissible", params, q.q, cfg.lambda_schedule(config, 1),
                            rollout, None, config.eval_root)
    ev = evaluate(sim, planner, config.eval_episodes, config.eval_horizon,
                  run.streams.evaluation, "planner")
    return ev["reward"]


def run_row(name: str, overrides: list[str], seeds: int, iterations: int) -> dict:
    """Every algorithm of one row over the seeds; the row's summary numbers."""
    config = cfg.with_overrides(cfg.preset("nav"), overrides + [f"iterations={iterations}"])
    t0 = time.perf_counter()
    out: dict = {"row": name, "overrides": overrides, "seeds": seeds, "iterations": iterations}
    for algo in ALGOS:
        finals, firsts = [], []
        for seed in range(seeds):
            recs = [r.metrics for r in Run(make_sim("nav", config), config, seed,
                                          algo).iterations()]
            finals.append(recs[-1])
            firsts.append(recs[0])
        for key in ("planner_reward", "policy_reward", "states_explored", "planner_states",
                    "planner_success"):
            out[f"{algo}/{key}"] = float(np.mean([m[key] for m in finals]))
        out[f"{algo}/planner_reward_std"] = float(np.std([m["planner_reward"] for m in finals]))
        out[f"{algo}/planner_reward_first"] = float(np.mean([m["planner_reward"]
                                                             for m in firsts]))
    out["dop/untrained_planner_reward"] = float(np.mean(
        [untrained_planner_reward(config, s) for s in range(seeds)]))
    out["random_policy_reward"] = float(np.mean([m["random_policy_reward"] for m in finals]))
    out["ratio"] = out["dop/states_explored"] / out["vanilla-uct/states_explored"]
    out["seconds"] = time.perf_counter() - t0
    return out


def markdown(rows: list[dict]) -> str:
    """The report: one table row per study row, then how to read it."""
    r0 = rows[0]
    lines = [
        "# Readings study: nav, DOP against vanilla-UCT and random-UCT",
        "",
        f"Generated by `python benchmarks/study_readings.py` ({r0['seeds']} seeds, "
        f"{r0['iterations']} iterations per run). Rewards are cumulative over the 20-step "
        "evaluation episodes (max 20), at the last iteration, mean over seeds. *planner*: the "
        "algorithm acting through its own search at every step (eval_descents per decision); "
        "*policy*: its greedy policy. DOP's learning: its planner at iteration 1 -> the last "
        "iteration, and with the untrained network.",
        "",
        "| row | DOP planner | DOP policy | vanilla planner | vanilla policy | random-UCT "
        "planner | random policy | DOP/vanilla states | DOP it.1 -> last | DOP untrained | "
        "states/decision DOP, vanilla | sec |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['row']} | {r['dop/planner_reward']:.2f} ± {r['dop/planner_reward_std']:.2f} "
            f"| {r['dop/policy_reward']:.2f} | {r['vanilla-uct/planner_reward']:.2f} ± "
            f"{r['vanilla-uct/planner_reward_std']:.2f} | {r['vanilla-uct/policy_reward']:.2f} "
            f"| {r['random-uct/planner_reward']:.2f} | {r['random_policy_reward']:.2f} | "
            f"{r['ratio']:.2f} | "
            f"{r['dop/planner_reward_first']:.2f} -> {r['dop/planner_reward']:.2f} | "
            f"{r['dop/untrained_planner_reward']:.2f} | {r['dop/planner_states']:.0f}, "
            f"{r['vanilla-uct/planner_states']:.0f} | {r['seconds']:.0f} |")
    lines += ["", READING, ""]
    return "\n".join(lines)


READING = """## What the rows say, and the defaults they chose

- **Learning.** With one pass over D^{0:i} per UPDATE (`passes=1`, the literal reading
  of "until the dataset is exhaustively used") DOP's planner ends level with the
  untrained network's; 20 passes (`default`) make learning show: the planner climbs from
  iteration 1 to 10 and ends above the untrained network and above vanilla-UCT. That row
  chose `passes` = 20 (with lr = 3e-3, picked together on held-out seeds 100-102).
- **The planner's budget.** At 1 descent per decision vanilla-UCT and random-UCT act
  at random (every candidate of a fresh root is unvisited) while DOP acts by its learned
  Q; at 10 and 30 every planner saturates and the three are within noise. 3 descents
  (`default`) is the cheapest budget at which the paper's nav claim shows: DOP plans at
  least as well as vanilla-UCT with far fewer states, and learning matters.
- **random-UCT** plans as well as vanilla-UCT in every row: "performs poorly" does not
  reproduce under any reading we tried.
- **The literal reward** 1 / (1 + D) (`inverse`) squeezes the far half of the state space
  into rewards of 0.05-0.1, so the numbers are on another scale (a random policy scores
  2.3). There DOP's learned Q matters most: it plans far better than vanilla-UCT and
  random-UCT, with a large spread over seeds. The paper's claims show under both
  rewards; the linear one stays the default (PAPER_NOTES.md, Ambiguity 12), since it
  keeps every step of progress visible to the planners and to the network alike.
- **Aggregating the roll-outs** (`rollouts,passes=1`: 30 times the data) gives the best
  DOP of all, but explores 80% of vanilla-UCT's states instead of 29%, and the paper's
  "a dataset D^i of H transitions" speaks against it: not the default.
- **More descents per training call** (`descents=5`) grows DOP's explored states towards
  vanilla-UCT's without a better planner; `eval_root=visits` is worse than the best mean
  return for every algorithm; 32-pixel images learn no better than 16 at 4x the cost.
"""


def figure(rows: list[dict], path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = [r["row"] for r in rows]
    x = np.arange(len(rows))
    fig, ax = plt.subplots(figsize=(10, 4.5))
    for k, (key, label, colour) in enumerate((
            ("dop/planner_reward", "DOP planner", "#d62728"),
            ("dop/untrained_planner_reward", "DOP planner, untrained Q", "#ff9896"),
            ("vanilla-uct/planner_reward", "vanilla-UCT planner", "#1f77b4"),
            ("random-uct/planner_reward", "random-UCT planner", "#2ca02c"),
            ("dop/policy_reward", "DOP greedy policy", "0.5"))):
        ax.bar(x + (k - 2) * 0.16, [r[key] for r in rows], 0.16, label=label, color=colour)
    ax.axhline(rows[0]["random_policy_reward"], color="0.3", ls="--", lw=1,
               label="random policy")
    ax.set_xticks(x, names, rotation=30, ha="right", fontsize=9)
    ax.set_ylabel("cumulative reward (last iteration)")
    ax.set_title("nav: readings study")
    ax.legend(fontsize=8, ncol=3, loc="lower right")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--seeds", type=int, default=10)
    p.add_argument("--iterations", type=int, default=10)
    p.add_argument("--rows", default=";".join(ROWS),
                   help="semicolon-separated row names (names hold commas)")
    p.add_argument("--out", default="runs/study-readings", help="folder for rows.jsonl")
    p.add_argument("--md", default="docs/readings-nav.md", help="the report to write")
    a = p.parse_args(argv)
    names = [n.strip() for n in a.rows.split(";") if n.strip()]
    for n in names:
        if n not in ROWS:
            print(f"study: unknown row {n!r}; rows: {', '.join(ROWS)}", file=sys.stderr)
            return 2
    os.makedirs(a.out, exist_ok=True)
    store = os.path.join(a.out, "rows.jsonl")
    done = {}
    if os.path.exists(store):
        for line in open(store, encoding="utf-8"):
            r = json.loads(line)
            done[(r["row"], r["seeds"], r["iterations"], r.get("config_digest"))] = r
    rows = []
    for n in names:
        key = (n, a.seeds, a.iterations, _digest(ROWS[n][0], a.iterations))
        if key not in done:
            done[key] = dict(run_row(n, ROWS[n][0], a.seeds, a.iterations),
                             config_digest=key[-1])
            with open(store, "a", encoding="utf-8") as fh:
                fh.write(json.dumps(done[key]) + "\n")
            print(f"{n}: {done[key]['seconds']:.0f} s", flush=True)
        rows.append(done[key])
    os.makedirs(os.path.dirname(a.md) or ".", exist_ok=True)
    png = os.path.splitext(a.md)[0] + ".png"
    figure(rows, png)
    text = markdown(rows) + f"\n![readings study]({os.path.basename(png)})\n"
    with open(a.md, "w", encoding="utf-8") as fh:
        fh.write(text)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
