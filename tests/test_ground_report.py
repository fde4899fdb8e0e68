"""The ground-truth and budget sections of REPRODUCTION.md (refdop.reproduce.ground), on
hand-made series whose answers are known."""

import math

import numpy as np
import pytest

from refdop.reproduce import ground
from refdop.reproduce.stats import COLUMNS, Series, budget_points


def _series(algo, reward, budget=None, **cols):
    data = {c: np.full((2, 1), np.nan) for c in COLUMNS}
    data["reward"] = np.array([[reward], [reward]], float)
    for k, v in cols.items():
        data[k] = np.array([[v], [v]], float)
    pts = {}
    for d, (calls, r) in (budget or {}).items():
        pts[d] = {"reward": np.array([r - 1, r + 1.0]), "sim_calls": np.array([calls] * 2, float),
                  "states": np.array([calls / 10] * 2)}
    return Series("nav", algo, (0, 1), data, np.zeros(2), pts)


def test_read_at_is_linear_in_log_calls_and_never_extrapolates():
    calls, reward = np.array([100.0, 1000.0]), np.array([10.0, 16.0])
    assert ground.read_at(calls, reward, 100.0) == 10.0
    assert ground.read_at(calls, reward, math.sqrt(1e5)) == pytest.approx(13.0)
    assert math.isnan(ground.read_at(calls, reward, 99.0))
    assert math.isnan(ground.read_at(calls, reward, 1001.0))
    assert math.isnan(ground.read_at(np.array([125.0, 125.0]), reward, 125.0))  # a point
    assert ground.is_point(np.array([0.0, 5.0])) and ground.is_point(np.array([7.0]))


def test_equal_calls_names_the_leader_and_the_points():
    runs = {"dop": _series("dop", 14, {1: (100, 12), 3: (1000, 16)}),
            "vanilla-uct": _series("vanilla-uct", 15, {1: (500, 10), 3: (2000, 18)}),
            "one-step": _series("one-step", 18.5, {1: (125, 18.5), 3: (125, 18.5)})}
    text = "\n".join(ground.equal_calls(runs))
    # at 500 calls: DOP 12 + 4 log(5)/log(10) = 14.80 against vanilla-UCT's 10
    assert "| DOP | **14.80** | **16.00** |" in text and "| vanilla-UCT | 10.00 | 14.00 |" in text
    assert "500: DOP" in text and "1000: DOP" in text
    assert "one-step is one point: 18.50 with 125 calls" in text
    assert "the best curve is DOP (12.39)" in text  # DOP at 125 calls, vanilla-UCT starts at 500


def test_budget_table_and_ground_table_show_what_each_run_has():
    runs = {"dop": _series("dop", 14, {1: (100, 12)}, optimum=19.2, gap_closed=0.45,
                           q_spearman=0.1, q_recall=0.3, q_regret=0.25, planner_sim_calls=400),
            "vanilla-uct": _series("vanilla-uct", 15, optimum=19.2, gap_closed=0.55)}
    budget = "\n".join(ground.budget_table(runs))
    assert "| DOP | 12.00 (100 / 10) |" in budget and "vanilla" not in budget
    table = "\n".join(ground.ground_truth_table(runs))
    assert "| DOP | 14.00 | 19.20 | 45% | 0.10 | 30% | 0.250 | 400 |" in table
    assert "| vanilla-UCT | 15.00 | 19.20 | 55% | – | – | – | – |" in table
    no_optimum = {"dop": _series("dop", 3.0)}
    assert ground.ground_truth_table(no_optimum) == []


def test_budget_points_keep_the_budgets_every_seed_has():
    a = [{"descents": 1, "reward": 1.0, "sim_calls_per_decision": 10, "states_per_decision": 2},
         {"descents": 3, "reward": 2.0, "sim_calls_per_decision": 30, "states_per_decision": 4}]
    b = a[:1]
    pts = budget_points([a, b])
    assert list(pts) == [1] and pts[1]["sim_calls"].tolist() == [10.0, 10.0]
    assert budget_points([a, None]) == {} and budget_points([]) == {}


def test_a_task_without_budgets_says_how_to_run_them():
    from refdop.reproduce.writer import budget_section

    plain = {"dop": _series("dop", 3.0)}
    text = "\n".join(budget_section("handover", plain, ""))
    assert "does not set `eval_budgets` on handover" in text
    assert "--tasks handover --set eval_budgets=1,2,3,5,10,30" in text
    assert budget_section("handover", plain, "1,2") == []  # asked for, none finished yet
    curves = {"dop": _series("dop", 14, {1: (100, 12), 3: (1000, 16)})}
    text = "\n".join(budget_section("nav", curves, "1,3"))
    assert "#### nav: the planners against their budget" in text and "eval_budgets" not in text
