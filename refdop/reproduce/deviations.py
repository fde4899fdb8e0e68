"""Where refdop departs from the paper, or reads it where it is silent in a way that moves
the numbers: one row each, the paper's words or value beside ours, why, and where it is
measured. REPRODUCTION.md, the README and PAPER_NOTES.md show this table beside the
results (refdop.reproduce.blocks); refdop's values are read from refdop.config, so the
table follows the code.

    DEVIATIONS()  -> [Deviation]   the rows, in the order of the paper
"""

from __future__ import annotations

from dataclasses import dataclass

from refdop import config as cfg

#: nav's image side when Config.obs_size = 0 (sims.nav.Nav's default; a test checks it)
NAV_OBS = 16
#: fetch's and handover's image side when Config.obs_size = 0 (a test checks them)
OTHER_OBS = 32


@dataclass(frozen=True)
class Deviation:
    key: str  # the config key or topic
    paper: str
    refdop: str
    why: str
    where: str  # where it is measured or argued


def _g(x: float) -> str:
    return f"{x:.3g}"


def DEVIATIONS() -> list[Deviation]:  # noqa: N802 (a table, read like a constant)
    c, h = cfg.Config(), cfg.preset("handover")
    lam_end = cfg.lambda_schedule(c, c.iterations)
    return [
        Deviation("lr", "Adam, alpha = 0.15 (Sec. 4.1); 0.2 for handover (Sec. 4.4)",
                  f"{_g(c.lr)}; handover {_g(h.lr)} (the paper's ratio 0.2 / 0.15)",
                  "the paper's value diverges here: Adam moves every weight by about lr per "
                  "step (He-initialised fc1 weights have std 0.03), and on nav the TD loss "
                  "reached 2.4e6 by iteration 10 with the greedy policy at the random level "
                  "(offset reading of eps_A, 2 seeds); the paper's network (Fig. 2, not in "
                  "the text) evidently differed. Ours was chosen with `passes`",
                  "held-out seeds 100-102 (reproduction/choices.json, row `lr`); "
                  "`--set lr=0.15` restores the paper's"),
        Deviation("nav_reward", "nav: \"normalized between [0, 1]\", \"inversely proportional "
                  "to the sum of the minimum path steps\" (Sec. 4.2)",
                  f"`{c.nav_reward}`: r = 1 - D / 18",
                  "1 / D is infinite at the goal; 1 / (1 + D) squeezes the far half of the "
                  "states into [0.05, 0.1], below the network's error",
                  "PAPER_NOTES.md, Ambiguity 12; docs/readings-nav.md, row `inverse`"),
        Deviation("eps_mode", "eps_A = 0.3: an offset added to Eq. 2's threshold; \"the "
                  "probability for random admissible actions\" in Alg. 1",
                  f"`{c.eps_mode}`: with probability eps_A, one random action outside the "
                  "admissible set is added",
                  "the offset can only remove actions, against \"a certain amount of "
                  "exploration is guaranteed\"",
                  "PAPER_NOTES.md, Ambiguity 1; `--set eps_mode=offset`"),
        Deviation("lambda_step, lambda_max", "lambda \"initialized to 0.5 and increases with "
                  "the number of iterations i\" (Sec. 3.2); Alg. 1 passes lambda_0",
                  f"lambda_i = min({_g(c.lambda0)} + {_g(c.lambda_step)} (i - 1), "
                  f"{_g(c.lambda_max)}) ({_g(lam_end)} at nav's last iteration)",
                  "no schedule is given; linear, capped below 1, where Eq. 2 would admit the "
                  "maximisers only",
                  "PAPER_NOTES.md, Ambiguity 3"),
        Deviation("terminal", "Eq. 1 always bootstraps; transitions carry no terminal flag",
                  f"`{c.terminal}`: the goal keeps paying, y = r / (1 - gamma) into it",
                  "masking the bootstrap makes the goal worth less than hovering beside it",
                  "PAPER_NOTES.md, Ambiguity 4"),
        Deviation("passes", "\"until the dataset is exhaustively used\" (Sec. 3.1)",
                  f"{c.passes} passes over D^{{0:i}} per UPDATE",
                  "with one pass DOP's planner did not improve with learning; 20 was the "
                  "cheapest setting, on held-out seeds 100-102, at which it did",
                  "PAPER_NOTES.md, Ambiguity 18; docs/readings-nav.md, row `passes=1`"),
        Deviation("obs_size", "\"an image\" from an overlooking camera (no size given)",
                  f"nav {NAV_OBS}x{NAV_OBS}, fetch and handover {OTHER_OBS}x{OTHER_OBS}",
                  "4 pixels per nav square; 4.4x faster training per sample than 32x32, the "
                  "same learning on held-out seeds",
                  "PAPER_NOTES.md, section 2; docs/readings-nav.md, row `obs_size=32`"),
        Deviation("Q-CP", "the Q-CP algorithm of Riccio et al. 2018",
                  "our reconstruction: DOP's loop and search with a tabular Q (Q-learning, "
                  "alpha = 0.15) in place of the network",
                  "the Q-CP paper was not used in full: rebuilt from the DOP paper's account "
                  "of it",
                  "PAPER_NOTES.md, section 6"),
        Deviation("DQN's planner", "not said: DQN has no search",
                  "acts greedily in its Q-network at every decision",
                  "every algorithm is evaluated as a planner; DQN's only planner is its "
                  "greedy Q",
                  "PAPER_NOTES.md, Ambiguity 17 and section 6"),
        Deviation("eval_planner, eval_descents", "\"the cumulative reward obtained during "
                  "different executions of DOP\" (Sec. 4.1); no budget per decision",
                  f"every algorithm acts through its own search, {c.eval_descents} descents "
                  f"per decision, on {c.eval_episodes} fixed episodes of {c.eval_horizon} "
                  "steps per seed; the greedy policy is evaluated too",
                  "the compared algorithms are planners; 3 descents is the cheapest budget "
                  "at which DOP's and vanilla-UCT's nav rewards are comparable (first "
                  "chosen on the reported seeds, re-made on seeds 100-104: unchanged)",
                  "PAPER_NOTES.md, Ambiguities 15 and 17; docs/study-planning-nav.md, the "
                  "budget curve"),
        Deviation("explored states", "\"number of explored states\"",
                  "the states of the tree (expanded, executed, roots), not the roll-outs' "
                  "(those are `states_generated`)",
                  "the paper explains random-UCT's low count by its expansions",
                  "PAPER_NOTES.md, Ambiguity 6"),
        Deviation("simulators", "V-REP: a 7-DOF KUKA arm, a NAO humanoid, 3 Pioneer robots",
                  "planar 2-D scenes: a 7-link planar arm on a rail with a wrist yaw, a planar "
                  "NAO (pymunk contacts), a 4x4 grid",
                  "V-REP's scenes and models are not available; exact, seeded branching "
                  "from any state",
                  "PAPER_NOTES.md, Ambiguity 16; sims/"),
        Deviation("DOP-real", "the learned handover policy on a real NAO (Fig. 5)",
                  "not done", "no robot: simulators only",
                  "the claim handover-real: untestable here"),
        Deviation("std", "\"standard deviation\" (Fig. 3, line width; ddof not given)",
                  "tables and figures: the population std of the runs (ddof = 0), as "
                  "refdop.run prints; the paired tests: the sample std (ddof = 1)",
                  "ddof = 0 describes the 10 runs at hand; a t-test needs the unbiased "
                  "variance",
                  "refdop/reproduce/stats.py, refdop/reproduce/paired.py"),
    ]
