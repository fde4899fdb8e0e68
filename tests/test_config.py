"""Config: paper defaults, presets, validation messages, --set parsing, seeding."""

import dataclasses

import numpy as np
import pytest

from refdop import algorithms
from refdop import config as cfg
from refdop.errors import RefdopError
from refdop.seeding import STREAMS, make_streams


def test_paper_defaults():
    c = cfg.Config()
    assert (c.H, c.M, c.lambda0, c.eps_A, c.C, c.gamma, c.noise) == \
        (4, 3, 0.5, 0.3, 0.7, 0.8, 0.05)
    assert cfg.preset("nav").iterations == 10
    assert cfg.preset("fetch").iterations == 7
    h = cfg.preset("handover")
    # the paper's alpha (0.15; handover 0.2) diverges with our network (PAPER_NOTES.md):
    # our lr is 1e-3, and handover keeps the paper's ratio 0.2 / 0.15
    assert c.lr == 3e-3 and h.iterations == 3 and h.lr == pytest.approx(3e-3 * 0.2 / 0.15)


def test_every_field_documented():
    for f in dataclasses.fields(cfg.Config):
        assert f.metadata["doc"], f.name
        assert f.name in cfg.help_table()


BAD = {
    "H": 0, "M": -1, "lambda0": 1.0, "eps_A": 1.5, "C": -0.1, "lr": 0.0, "gamma": 1.0,
    "noise": -0.01, "iterations": 0, "T": 0, "rollout_cap": -1, "rollout_eps": 2.0,
    "lambda_step": -1.0, "lambda_max": 1.0, "eps_mode": "both", "descents": 0,
    "update": "never", "dataset_rollouts": 1, "batch_size": 0, "passes": 0,
    "terminal": "zero", "pi0": "expert", "beta1": 1.0, "beta2": -0.5, "adam_eps": 0.0,
    "grad_clip": -1.0, "conv_filters": 0, "hidden": 0, "key": "hash", "xi": 0.0,
    "eval_episodes": 0, "eval_horizon": 0, "eval_planner": "yes", "eval_descents": 0,
    "eval_root": "best", "nav_reward": "square", "obs_size": -1, "rollout_policy": "expert",
    "eval_budgets": "1,0", "eval_disagreement": "yes",
}
#: a bad value of every algorithm's own parameter, by the algorithm that owns it
BAD_PARAMS = {
    "dqn": {"dqn_replay": 0, "dqn_target_sync": 0, "dqn_eps_start": 1.5, "dqn_eps_end": -0.1,
            "dqn_eps_decay": 0, "dqn_train_every": 0, "dqn_budget": -1, "dqn_loss": "l1"},
    "td-search": {"td_alpha": 0.0, "td_lambda": 1.5, "td_eps": -0.5, "td_episodes": -1},
    "qcp": {"qcp_alpha": 0.0, "qcp_q0": float("inf")},
}
PARAM_CASES = [(a, k) for a, d in BAD_PARAMS.items() for k in d]


def test_bad_table_covers_every_field():
    assert set(BAD) == set(cfg.field_names())
    for name in algorithms.names():
        t = algorithms.get(name).params_type
        assert set(BAD_PARAMS.get(name, {})) == set(cfg.field_names(t) if t else ())


@pytest.mark.parametrize("name", sorted(BAD))
def test_invalid_value_raises_naming_field(name):
    with pytest.raises(RefdopError) as e:
        cfg.Config(**{name: BAD[name]})
    msg = str(e.value)
    assert msg.startswith(f"{name} must be ") and "got" in msg and "\n" not in msg


@pytest.mark.parametrize(("algo", "name"), PARAM_CASES)
def test_invalid_algorithm_parameter_raises_naming_it(algo, name):
    with pytest.raises(RefdopError) as e:
        algorithms.get(algo).params_type(**{name: BAD_PARAMS[algo][name]})
    assert str(e.value).startswith(f"{name} must be ") and "\n" not in str(e.value)


def test_set_routes_each_key_to_its_owner():
    core, own = algorithms.split_sets(["T=3", "dqn_replay=50", "qcp_q0=1"],
                                      ["dop", "dqn", "qcp"])
    assert core == ["T=3"] and own == {"dop": [], "dqn": ["dqn_replay=50"], "qcp": ["qcp_q0=1"]}
    with pytest.raises(RefdopError, match="unknown config key 'dqn_replay'"):
        algorithms.split_sets(["dqn_replay=50"], ["dop"])  # no algorithm of the run has it


def test_message_format_example():
    with pytest.raises(RefdopError, match=r"^H must be an integer >= 1, got 0$"):
        cfg.Config(H=0)
    with pytest.raises(RefdopError, match=r"^gamma must be a number in \[0, 1\), got 1.0$"):
        cfg.Config(gamma=1.0)


def test_type_checks():
    with pytest.raises(RefdopError, match="H must be an integer"):
        cfg.Config(H=2.5)
    with pytest.raises(RefdopError, match="gamma"):
        cfg.Config(gamma=float("nan"))
    with pytest.raises(RefdopError, match="lambda_max must be >= lambda0"):
        cfg.Config(lambda0=0.6, lambda_max=0.55)


def test_overrides_parse_and_check_types():
    c = cfg.with_overrides(cfg.preset("nav"), ["H=6", "gamma=0.9", "dataset_rollouts=true",
                                               "eps_mode=probability"])
    assert (c.H, c.gamma, c.dataset_rollouts, c.eps_mode) == (6, 0.9, True, "probability")
    for bad, match in [("H=abc", "H must be an integer"), ("H=2.5", "H must be an integer"),
                       ("nope=1", "unknown config key 'nope'"), ("H", "key=value"),
                       ("gamma=1", "gamma must be"), ("dataset_rollouts=maybe", "true or false")]:
        with pytest.raises(RefdopError, match=match):
            cfg.with_overrides(cfg.Config(), [bad])


def test_unknown_task():
    with pytest.raises(RefdopError, match="unknown task 'maze'"):
        cfg.preset("maze")


def test_round_trip_dict():
    c = cfg.with_overrides(cfg.preset("handover"), ["T=3"])
    assert cfg.from_dict(cfg.to_dict(c)) == c
    with pytest.raises(RefdopError, match="unknown config key"):
        cfg.from_dict({**cfg.to_dict(c), "bogus": 1})


def test_lambda_schedule_increases_and_is_capped():
    c = cfg.Config()
    lams = [cfg.lambda_schedule(c, i) for i in range(1, 30)]
    assert lams[0] == 0.5
    assert all(b >= a for a, b in zip(lams, lams[1:], strict=False))
    assert max(lams) == c.lambda_max < 1
    assert lams[2] == pytest.approx(0.6)


def test_streams_are_independent_and_reproducible():
    a, b = make_streams(7), make_streams(7)
    for name in STREAMS[:-1]:
        assert np.array_equal(getattr(a, name).random(5), getattr(b, name).random(5))
    draws = [getattr(make_streams(7), n).random() for n in STREAMS[:-1]]
    assert len(set(draws)) == len(draws)
    assert make_streams(7).sim.random() != make_streams(8).sim.random()
