"""The paper's nav claims that reproduce at the defaults (Sec. 4.2, Fig. 3), on seeds 200-204
(disjoint from the reported seeds 0-9 and from the seeds 100 and up that chose readings).

Default config (I = 10, T = 10, the paper's meta-parameters; planner budget
eval_descents = 3) of `python -m refdop.run nav --algo vanilla-uct,random-uct,dop
--seed 200 --seeds 5`. The runs train with the
planner evaluation off (it never changes training: tests/test_planner.py), and the
harness's own planner evaluation runs after iterations 1 and 10. Measured when this
test was written (means over the 5 seeds):

    algo          planner reward, it. 10 (std)   it. 1    explored states
    DOP            16.76 (1.62)                    14.80     844
    vanilla-UCT    15.58 (0.42)                    15.67    2639
    random-UCT     15.55 (0.16)                    15.50     329
    random policy  10.08

Asserted, with room for another BLAS (a learned network's bits may differ there):
DOP's planner reward is comparable to vanilla-UCT's (not below it by more than their
pooled std; here it is above), well above the random policy's, and it grows with
learning (iteration 10 against iteration 1), with at most 60% of vanilla-UCT's
explored states.
"""

import numpy as np
import pytest

from refdop import config as cfg
from refdop.experiment.harness import Run, make_sim

SEEDS = range(200, 205)

#: several minutes of nav runs: outside the suite's budget
pytestmark = pytest.mark.benchmark


def _run(algo: str, seed: int) -> dict:
    c = cfg.preset("nav")
    run = Run(make_sim("nav", c), cfg.with_overrides(c, ["eval_planner=false"]), seed, algo)
    recs = run.iterations()
    next(recs)
    run.config = c  # the planner evaluation of the defaults, after iteration 1 ...
    first = run.evaluate_planner(1)["reward"]
    run.config = cfg.with_overrides(c, ["eval_planner=false"])
    last = list(recs)[-1].metrics
    run.config = c  # ... and after iteration 10
    return dict(last, planner_reward=run.evaluate_planner(c.iterations)["reward"],
                planner_first=first)


@pytest.fixture(scope="module")
def final():
    out = {}
    for algo in ("dop", "vanilla-uct", "random-uct"):
        runs = [_run(algo, s) for s in SEEDS]
        out[algo] = {k: float(np.mean([m[k] for m in runs]))
                     for k in ("planner_reward", "planner_first", "states_explored",
                               "random_policy_reward")}
        out[algo]["planner_std"] = float(np.std([m["planner_reward"] for m in runs]))
    print(out)
    return out


def test_dop_explores_fewer_states_than_vanilla_and_more_than_random_uct(final):
    dop, van, rnd = final["dop"], final["vanilla-uct"], final["random-uct"]
    assert dop["states_explored"] <= 0.6 * van["states_explored"]   # measured 0.32
    assert dop["states_explored"] > 1.5 * rnd["states_explored"]    # measured 2.56


def test_dop_plans_as_well_as_vanilla_uct(final):
    dop, van = final["dop"], final["vanilla-uct"]
    pooled = np.sqrt((dop["planner_std"] ** 2 + van["planner_std"] ** 2) / 2)
    assert dop["planner_reward"] >= van["planner_reward"] - pooled  # measured +1.17


def test_dop_plans_well_above_the_random_policy(final):
    dop = final["dop"]
    assert dop["planner_reward"] > dop["random_policy_reward"] + 3.0  # measured +6.67


def test_learning_improves_dops_planner(final):
    dop = final["dop"]
    assert dop["planner_reward"] > dop["planner_first"] + 1.0  # measured +1.95
