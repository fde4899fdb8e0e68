"""The evaluation protocol (refdop/experiment/evaluate.py) and the cached Q policy."""

import numpy as np
import pytest

from refdop import config as cfg
from refdop.agent.policy import QPolicy, RandomPolicy
from refdop.errors import RefdopError
from refdop.experiment.evaluate import evaluate, start_states
from refdop.experiment.harness import run_dop
from refdop.nn import QNetwork
from refdop.search.explored import ImageKeyer
from refdop.seeding import children, make_streams
from sims.nav import Nav


def test_every_evaluation_faces_the_same_episodes():
    sim, seq = Nav(), make_streams(0).evaluation
    a = evaluate(sim, RandomPolicy(125), 20, 20, seq)
    b = evaluate(sim, RandomPolicy(125), 20, 20, seq)
    assert a == b
    s1 = start_states(sim, 5, children(seq, 3)[0])
    s2 = start_states(sim, 5, children(seq, 3)[0])
    assert np.array_equal(s1, s2)
    assert evaluate(sim, RandomPolicy(125), 20, 20, make_streams(1).evaluation) != a


class _Scripted:
    """Moves robot 0 right (action 3) and the others not at all."""

    def act(self, states, rng):
        return np.full(len(states), 3, np.int64)


class _TwoStepsFromGoal(Nav):
    """Every start state: robot 0 two squares left of its target, the others on theirs."""

    def reset(self, rng):
        return np.array([13, 12, 3, 15, 12, 3])


def test_metric_on_paper_goal_keeps_paying():
    """Without noise: rewards 1 - 1/18, then 1 (the goal), then 1 per remaining step."""
    out = evaluate(_TwoStepsFromGoal(noise=0.0), _Scripted(), 1, 6, make_streams(0).evaluation)
    assert out["reward"] == pytest.approx((1 - 1 / 18) + 1 + 4 * 1.0)
    assert out["success"] == 1.0


def test_qpolicy_cache_matches_the_network_and_survives_a_restart():
    sim = Nav()
    rng = np.random.default_rng(0)
    net = QNetwork(obs_shape=sim.obs_shape, n_actions=125, rng=rng)
    states = np.stack([sim.reset(rng) for _ in range(12)])
    direct = net.q_values(sim.observe_batch_u8(states).astype(np.float32) / np.float32(255))
    p = QPolicy(net, sim)
    p.MAX_CACHED = 4  # forces restarts
    for lo in range(0, 10, 3):
        q = p.q(states[lo:lo + 3])
        np.testing.assert_allclose(q, direct[lo:lo + 3], rtol=1e-6, atol=1e-6)
    assert np.array_equal(p.act(states[:5]), np.argmax(p.q(states[:5]), axis=1))


def test_image_keyer_lookup_adds_nothing():
    sim = Nav()
    rng = np.random.default_rng(2)
    states = np.stack([sim.reset(rng) for _ in range(6)])
    keyer = ImageKeyer(sim.observe_u8, 0.05)
    keyer.keys(states[:3])
    assert list(keyer.lookup(states))[:3] == [0, 1, 2]
    assert len(keyer) == 3 and all(k == -1 for k in keyer.lookup(states[3:]))


def test_search_starting_at_the_goal_leaves_the_dataset_empty_and_update_waits():
    """pi^0's first step can reach the goal; UPDATE on an empty D^{0:i} is skipped."""
    c = cfg.with_overrides(cfg.preset("nav"), ["iterations=1", "T=1", "update=step",
                                               "eval_episodes=1", "eval_horizon=2"])
    for seed in range(1200):  # find a seed whose first executed step is the goal
        sim, streams = Nav(), make_streams(seed)
        s = sim.reset(streams.sim)
        a = RandomPolicy(125).act(s[None], streams.search)
        if sim.step(s, int(a[0]), streams.sim)[2]:
            break
    else:
        pytest.skip("no seed below 1200 reaches the goal in one step")
    h = run_dop(Nav(), c, seed)
    assert h.records[0].metrics["dataset"] == 0 and h.records[0].metrics["loss"] is None


def test_simulator_and_config_noise_must_agree():
    with pytest.raises(RefdopError, match="noise"):
        run_dop(Nav(noise=0.05), cfg.with_overrides(cfg.preset("nav"), ["noise=0.2"]), 0)
