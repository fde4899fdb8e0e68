"""Every registered algorithm through the CLI, and the registry's promise: adding an
algorithm is one module plus one `register` line (here, a toy registered in the test)."""

import json
import sys

import numpy as np
import pytest

from refdop import algorithms
from refdop.agent.policy import RandomPolicy
from refdop.algorithms.base import COUNTERS, Algorithm
from refdop.errors import RefdopError
from refdop.run import main

TINY = ["--seeds", "1", "--iterations", "1", "--quiet", "--set", "T=1", "--set",
        "eval_episodes=2", "--set", "eval_horizon=2", "--set", "eval_descents=1"]


def _lines(out):
    return [json.loads(x) for x in (out / "results.jsonl").read_text().splitlines()]


@pytest.mark.parametrize("task", ["nav", "fetch", "handover"])
def test_every_registered_algorithm_runs_one_iteration_of_every_task(task, tmp_path):
    names = algorithms.names()
    out = tmp_path / task
    assert main([task, "--algo", ",".join(names), "--out", str(out), *TINY]) == 0
    lines = _lines(out)
    assert sorted(x["algo"] for x in lines) == sorted(names)
    keys = set(lines[0]["metrics"])
    for x in lines:  # one common schema
        assert set(x["metrics"]) == keys and set(COUNTERS) <= keys
        assert x["metrics"]["planner_reward"] is not None


class Toy(Algorithm):
    """A toy: acts uniformly at random, counts its steps, learns nothing."""

    def collect(self, i, tick):
        s = self.sim.reset(self.streams.sim)
        for _ in range(3):
            s, _, _ = self.sim.step(s, int(self.streams.search.integers(self.sim.n_actions)),
                                    self.streams.sim)
            tick()
        self.steps = getattr(self, "steps", 0) + 3
        return 3

    def update(self, i):
        pass

    def policy(self):
        return RandomPolicy(self.sim.n_actions)

    def counters(self):
        return {k: None for k in COUNTERS} | dict(states_explored=0, states_new=0,
                                                  sim_calls=self.steps)


def test_a_toy_algorithm_joins_with_one_register_line(tmp_path, capsys):
    sys.modules[__name__].Toy = Toy
    algorithms.register(algorithms.AlgoSpec("toy", "Toy", "#000000",
                                            algorithm=f"{__name__}:Toy"))
    try:
        assert main(["nav", "--algo", "toy,dop", "--out", str(tmp_path), *TINY]) == 0
        assert main(["nav", "--algo", "toy", "--out",
                     str(tmp_path / "again"), *TINY]) == 0
    finally:
        algorithms.unregister("toy")
    toy = [x for x in _lines(tmp_path) if x["algo"] == "toy"]
    assert len(toy) == 1 and toy[0]["metrics"]["sim_calls"] == 3
    assert toy[0]["metrics"] == _lines(tmp_path / "again")[0]["metrics"]  # deterministic
    assert (tmp_path / "figure.png").exists()
    with pytest.raises(RefdopError, match="unknown algo 'toy'"):  # unregistered again
        algorithms.get("toy")


def test_registry_refuses_a_class_that_is_not_an_algorithm():
    algorithms.register(algorithms.AlgoSpec("not-one", "x", "#000000",
                                            algorithm="numpy:ndarray"))
    try:
        with pytest.raises(ValueError, match="not an Algorithm"):
            algorithms.get("not-one").build(None, None, None, None, None)
    finally:
        algorithms.unregister("not-one")
    with pytest.raises(ValueError, match="either a rule and a learner"):
        algorithms.AlgoSpec("half", "x", "#000000", rule="all")
    assert np.all([isinstance(algorithms.get(n).colour, str) for n in algorithms.names()])


@pytest.mark.parametrize("algo", ["dop", "qcp"])
def test_progress_ticks_inside_the_update_and_the_evaluation(algo):
    """A long UPDATE or evaluation must not look hung: the harness's tick runs per Adam
    step (DOP) or pass (Q-CP), per search call, and per evaluation step."""
    from refdop import config as cfg
    from refdop.experiment.harness import Run, make_sim

    c = cfg.with_overrides(cfg.preset("nav"), ["iterations=1", "T=2", "passes=7",
                                               "eval_episodes=2", "eval_horizon=3",
                                               "eval_descents=1"])
    ticks = []
    rec = next(Run(make_sim("nav", c), c, 0, algo).iterations(tick=lambda: ticks.append(1)))
    per_update = rec.metrics["updates"] if algo == "dop" else c.passes
    assert len(ticks) == c.T + per_update + 2 * c.eval_horizon + c.eval_horizon  # floor too
