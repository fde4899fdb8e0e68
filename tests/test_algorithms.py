"""Every registered algorithm through the CLI, and the registry's promise: adding an
algorithm is one module plus one `register` line (here, a toy registered in the test)."""

import json
import sys
import types

import numpy as np
import pytest

from refdop import algorithms
from refdop.agent.policy import RandomPolicy
from refdop.algorithms.base import COUNTERS, Algorithm, Rollout
from refdop.errors import RefdopError
from refdop.run import main

TINY = ["--seeds", "1", "--iterations", "1", "--quiet", "--set", "T=1", "--set",
        "eval_episodes=2", "--set", "eval_horizon=2", "--set", "eval_descents=1"]


def _lines(out):
    return [json.loads(x) for x in (out / "results.jsonl").read_text().splitlines()]


@pytest.mark.parametrize("task", ["nav", *(pytest.param(t, marks=pytest.mark.benchmark)
                                          for t in ("fetch", "handover"))])
def test_every_registered_algorithm_runs_one_iteration_of_every_task(task, tmp_path, capsys):
    """Every algorithm of the paper runs on every task; a reference planner or diagnostic
    runs on the tasks its entry names, and elsewhere is refused in one line (they need
    the exact solver, which handover's state space is too large for)."""
    names = [n for n in algorithms.names()
             if algorithms.get(n).role == "paper" or task in algorithms.get(n).tasks]
    out = tmp_path / task
    assert main([task, "--algo", ",".join(names), "--out", str(out), *TINY]) == 0
    lines = _lines(out)
    assert sorted(x["algo"] for x in lines) == sorted(names)
    keys = set(lines[0]["metrics"])
    for x in lines:  # one common schema
        assert set(x["metrics"]) == keys and set(COUNTERS) <= keys
        assert x["metrics"]["planner_reward"] is not None
    capsys.readouterr()
    for n in sorted(set(algorithms.names()) - set(names)):
        assert main([task, "--algo", n, "--out", str(tmp_path / n), *TINY]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and "Traceback" not in err and task in err, err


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


@pytest.mark.benchmark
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


class CountLearner:
    """A toy Learner (refdop.algorithms.base.Learner): Q(s, a) = -(times a was executed
    in D^{0:i-1}), the same for every s, frozen per iteration; so Eq. 2 admits the least
    tried actions, and pi is greedy in it (lowest index on ties)."""

    def __init__(self, sim, config, params, streams, search):
        self.sim = sim
        self.counts = np.zeros(sim.n_actions)  # D^{0:i}'s executed actions
        self.frozen = self.counts.copy()       # pi^{i-1}'s
        self.n = self.updates = 0

    def q_fn(self, states):
        return np.tile(-self.frozen, (len(states), 1))

    def rollout(self):
        return Rollout("random")

    def aggregate(self, batch):
        np.add.at(self.counts, batch.actions, 1)
        self.n += len(batch)

    def update(self, i, tick=None):
        self.updates += 1

    def next_policy(self):
        self.frozen = self.counts.copy()
        return self.policy()

    def policy(self):
        best = int(np.argmax(-self.frozen))
        return types.SimpleNamespace(act=lambda states, rng: np.full(len(states), best,
                                                                     np.int64))

    def planning(self):
        frozen = self.frozen.copy()
        return (lambda states: np.tile(-frozen, (len(states), 1))), Rollout("random")

    def counters(self):
        return dict(dataset=self.n, loss=None, updates=self.updates)

    def checkpoint(self):
        return None


def test_a_toy_rule_and_learner_run_through_the_cli_deterministically(tmp_path):
    """Algorithm 1 composed in a test: the admissible rule plus CountLearner, registered
    with one line, through `refdop.run.main`; the same results twice."""
    sys.modules[__name__].CountLearner = CountLearner
    algorithms.register(algorithms.AlgoSpec("toy-learner", "Toy learner", "#777777",
                                            rule="admissible",
                                            learner=f"{__name__}:CountLearner"))
    assert TINY[2:4] == ["--iterations", "1"]
    args = [*TINY[:2], "--iterations", "2", *TINY[4:]]
    try:
        for out in ("a", "b"):
            assert main(["nav", "--algo", "toy-learner", "--out", str(tmp_path / out),
                         *args]) == 0
    finally:
        algorithms.unregister("toy-learner")
    a, b = _lines(tmp_path / "a"), _lines(tmp_path / "b")
    assert [x["metrics"] for x in a] == [x["metrics"] for x in b]  # deterministic
    assert [x["iteration"] for x in a] == [1, 2] and {x["algo"] for x in a} == {"toy-learner"}
    first, second = (x["metrics"] for x in a)
    assert first["dataset"] == first["transitions"] > 0
    assert second["dataset"] == first["dataset"] + second["transitions"]
    assert second["updates"] == 2 and second["loss"] is None
    assert first["candidates_mean"] == 125  # iteration 1: Q all 0, every action admitted
    assert second["candidates_mean"] < 125  # then Eq. 2 prunes the actions tried most
    assert second["planner_reward"] is not None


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
    # the policy's and the planner's evaluations, and the floor's (a random policy) and
    # the ceiling's (the exact optimum) on the same episodes
    assert len(ticks) == c.T + per_update + 2 * c.eval_horizon + 2 * c.eval_horizon
