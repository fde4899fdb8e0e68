"""DQN (Mnih et al. 2015, Algorithm 1) and its replay memory: refdop.algorithms.dqn, .replay."""

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from toysims import Bandit

from refdop import algorithms
from refdop import config as cfg
from refdop.algorithms.base import state_keys
from refdop.algorithms.dqn import (
    DQN,
    epsilon,
    huber_loss_and_grads,
    huber_td_loss,
    matched_budget,
)
from refdop.algorithms.replay import ReplayBuffer
from refdop.errors import RefdopError
from refdop.experiment.harness import run_algorithm
from refdop.nn.images import to_float_obs
from refdop.seeding import make_streams
from sims.nav import Nav

TINY = ["noise=0.0", "conv_filters=2", "hidden=8", "batch_size=4", "eval_episodes=2",
        "eval_horizon=5"]


def config_of(*overrides):
    """(Config, DQNParams) of the `key=value` overrides, each routed to its owner."""
    core, own = algorithms.split_sets([*TINY, *overrides], ["dqn"])
    return (cfg.with_overrides(cfg.preset("nav"), core),
            algorithms.get("dqn").make_params(own["dqn"]))


def dqn_of(sim, cp, seed=0):
    config, params = cp
    return DQN(sim, config, params, make_streams(seed), state_keys(sim, config))


def bandit_transition(buf, action):
    sim = Bandit()
    rng = np.random.default_rng(0)
    s = sim.reset(rng)
    s2, r, term = sim.step(s, action, rng)
    return buf.add(sim.observe_u8(s), action, r, sim.observe_u8(s2), term)


# --- the replay memory D ------------------------------------------------------------------
def test_replay_keeps_the_last_capacity_transitions_in_a_ring():
    buf = ReplayBuffer(4, (1, 2, 2))
    for t in range(10):
        img = np.full((1, 2, 2), t, np.uint8)
        assert buf.add(img, t, float(t), img + 1, t % 3 == 0) == t % 4
    assert len(buf) == 4 and buf.added == 10
    # transition t sits in slot t mod 4: slots 0..3 hold t = 8, 9, 6, 7
    assert buf.actions.tolist() == [8, 9, 6, 7]
    assert buf.rewards.tolist() == [8.0, 9.0, 6.0, 7.0]
    assert buf.terminals.tolist() == [False, True, True, False]
    assert buf.obs_u8[:, 0, 0, 0].tolist() == [8, 9, 6, 7]
    assert buf.next_obs_u8[:, 0, 0, 0].tolist() == [9, 10, 7, 8]


@given(st.integers(1, 8), st.lists(st.integers(0, 99), max_size=30))
def test_replay_holds_exactly_the_most_recent_transitions(capacity, actions):
    buf = ReplayBuffer(capacity, (1, 1, 1))
    img = np.zeros((1, 1, 1), np.uint8)
    for a in actions:
        buf.add(img, a, 0.0, img, False)
    assert len(buf) == min(len(actions), capacity)
    kept = actions[len(actions) - len(buf):]
    assert sorted(buf.actions.tolist()) == sorted(kept)


def test_replay_samples_uniformly():
    buf = ReplayBuffer(10, (1, 1, 1))
    img = np.zeros((1, 1, 1), np.uint8)
    for t in range(25):  # a wrapped ring: uniform over slots, not over insertion order
        buf.add(img, t, 0.0, img, False)
    n = 20_000
    counts = np.bincount(buf.indices(n, np.random.default_rng(0)), minlength=10)
    chi2 = float(((counts - n / 10) ** 2 / (n / 10)).sum())
    assert chi2 < 27.88  # 9 degrees of freedom, p = 0.001
    # and never outside the filled part
    small = ReplayBuffer(10, (1, 1, 1))
    for t in range(3):
        small.add(img, t, 0.0, img, False)
    assert set(small.indices(500, np.random.default_rng(1)).tolist()) == {0, 1, 2}


def test_replay_sampling_is_seeded():
    buf = ReplayBuffer(50, Bandit.obs_shape)
    for t in range(50):
        bandit_transition(buf, t % 2)
    a = buf.sample(16, np.random.default_rng(7))
    b = buf.sample(16, np.random.default_rng(7))
    c = buf.sample(16, np.random.default_rng(8))
    for name in ("obs", "actions", "rewards", "next_obs", "terminals"):
        assert np.array_equal(getattr(a, name), getattr(b, name))
    assert not np.array_equal(buf.indices(16, np.random.default_rng(7)),
                              buf.indices(16, np.random.default_rng(8)))
    assert a.obs.dtype == np.float32 and a.obs.shape == (16, 1, 8, 8)
    assert np.array_equal(a.rewards, a.actions.astype(float)) and len(c) == 16


def test_replay_refuses_bad_input():
    with pytest.raises(RefdopError, match="capacity"):
        ReplayBuffer(0, (1, 2, 2))
    buf = ReplayBuffer(3, (1, 2, 2))
    with pytest.raises(RefdopError, match="empty"):
        buf.sample(2, np.random.default_rng(0))
    with pytest.raises(RefdopError, match="obs_u8 must be uint8"):
        buf.add(np.zeros((1, 2, 2)), 0, 0.0, np.zeros((1, 2, 2), np.uint8), False)


# --- epsilon-greedy ---------------------------------------------------------------------------
def test_epsilon_decays_linearly_then_stays():
    assert [epsilon(t, 1.0, 0.1, 100) for t in (0, 25, 50, 100, 1000)] == pytest.approx(
        [1.0, 0.775, 0.55, 0.1, 0.1])


@given(st.floats(0, 1), st.floats(0, 1), st.integers(1, 500), st.integers(0, 1000))
def test_epsilon_stays_between_its_ends_and_moves_towards_the_end(start, end, decay, t):
    e, e_next = epsilon(t, start, end, decay), epsilon(t + 1, start, end, decay)
    assert min(start, end) - 1e-12 <= e <= max(start, end) + 1e-12
    assert (e_next - e) * (end - start) >= -1e-12
    assert epsilon(decay + t, start, end, decay) == pytest.approx(end)


def test_actions_follow_the_epsilon_schedule_over_the_run():
    # No Adam step (train_every > budget), so the greedy action never changes.
    c = config_of("dqn_eps_start=1.0", "dqn_eps_end=0.0", "dqn_eps_decay=400",
                  "dqn_budget=400", "dqn_train_every=10000", "dqn_replay=800")
    dqn = dqn_of(Bandit(), c)
    dqn.collect(1, lambda: None)
    dqn.collect(2, lambda: None)  # epsilon is counted over the run, not per iteration
    greedy = int(dqn.policy().act(np.zeros((1, 1), np.int64))[0])
    off = dqn.replay.actions != greedy
    # a random action differs from the greedy one with probability 1/2, so
    # E[off in the first 400] = sum_t eps_t / 2 = 100 (binomial sd < 10); none after
    assert 70 < off[:400].sum() < 130
    assert off[400:].sum() == 0 and dqn.steps == 800


# --- the target network -----------------------------------------------------------------------
def test_target_is_frozen_between_syncs_and_equals_q_after_one():
    c = config_of("dqn_target_sync=5", "lr=0.01")
    dqn = dqn_of(Bandit(), c)
    for t in range(8):
        bandit_transition(dqn.replay, t % 2)
    assert all(np.array_equal(dqn.target.params[k], p) for k, p in dqn.net.params.items())
    for step in range(1, 13):
        before = {k: p.copy() for k, p in dqn.target.params.items()}
        online = {k: p.copy() for k, p in dqn.net.params.items()}
        dqn.train_step(1)
        assert not np.array_equal(online["fc2.b"], dqn.net.params["fc2.b"])
        same_as_q = all(np.array_equal(dqn.target.params[k], p)
                        for k, p in dqn.net.params.items())
        unchanged = all(np.array_equal(dqn.target.params[k], p) for k, p in before.items())
        assert (same_as_q, unchanged) == ((True, False) if step % 5 == 0 else (False, True))
    assert dqn.updates == 12 and dqn.target is not dqn.net


# --- the loss -----------------------------------------------------------------------------------
def test_huber_loss_by_hand():
    q = np.zeros((2, 2), np.float32)
    loss, dq = huber_td_loss(q, np.array([0, 1]), np.array([0.5, 3.0]))
    # d = (-0.5, -3): 0.5 * 0.25 and 1 * (3 - 0.5), over B = 2
    assert loss == pytest.approx((0.125 + 2.5) / 2)
    assert dq.tolist() == [[-0.25, 0.0], [0.0, -0.5]] and dq.dtype == np.float32


def test_huber_equals_l2_while_every_td_error_is_small():
    dqn = dqn_of(Bandit(), config_of())
    for t in range(16):
        bandit_transition(dqn.replay, t % 2)
    batch = dqn.replay.sample(8, np.random.default_rng(0))
    y = dqn.net.td_targets(batch, 0.8, "mask", dqn.target)
    q = dqn.net.q_values(batch.obs)[np.arange(8), batch.actions]
    assert np.abs(q - y).max() <= 1.0  # the precondition: inside Huber's quadratic part
    l2, g2 = dqn.net.td_loss_and_grads(batch, 0.8, "mask", target_net=dqn.target)
    hub, gh = huber_loss_and_grads(dqn.net, batch, 0.8, "mask", dqn.target)
    assert hub == pytest.approx(l2, rel=1e-12)
    assert all(np.array_equal(g2[k], gh[k]) for k in g2)


# --- learning and the run -------------------------------------------------------------------
@pytest.mark.parametrize("loss", ["l2", "huber"])
def test_dqn_learns_the_better_arm_of_a_bandit(loss):
    c = config_of("iterations=2", "dqn_budget=150", "lr=0.01", "dqn_eps_decay=100",
                  "dqn_target_sync=10", "dqn_train_every=1", "eval_horizon=3",
                  f"dqn_loss={loss}")
    ticks = []
    h = run_algorithm(Bandit(), c[0], 0, "dqn", callback=ticks.append, params=c[1])
    s = np.zeros((1, 1), np.int64)
    q = h.net.q_values(to_float_obs(Bandit().observe_u8(s[0]))[None])[0]
    assert int(h.policy.act(s)[0]) == 1 and q[1] - q[0] > 2.0  # Q* = (0, 1 / (1 - 0.8))
    last = h.records[-1].metrics
    assert last["reward"] == 3.0 and last["success"] == 1.0
    assert [r.metrics["states_new"] for r in h.records] == [2, 0]  # s_0 and the goal


def test_collect_ticks_once_per_episode_and_counts_everything():
    c = config_of("dqn_budget=12", "dqn_train_every=2")
    dqn = dqn_of(Bandit(), c)
    ticks = []
    assert dqn.collect(1, lambda: ticks.append(1)) == 12
    assert len(ticks) == 12  # each bandit episode is one transition
    n = dqn.counters()
    # Adam steps at transitions 4, 6, ..., 12 (every 2nd, once D holds batch_size = 4)
    assert n["updates"] == 5 and n["sim_calls"] == 12 and n["dataset"] == 12
    assert n["states_explored"] == n["states_generated"] == 2
    assert (n["nodes_expanded"], n["lam"], n["candidates_mean"]) == (0, None, None)
    assert dqn.planner(1).policy is dqn.policy()


def test_matched_budget_follows_dops_search_cost():
    nav = cfg.preset("nav")
    assert matched_budget(nav) == 10 * 1 * 4 * (2 + 3 * 10) == 1280
    c = config_of("T=1", "H=2", "M=1", "rollout_cap=1", "descents=2")
    assert matched_budget(c[0]) == 12 and dqn_of(Bandit(), c).budget == 12
    assert dqn_of(Bandit(), config_of("dqn_budget=7")).budget == 7


def test_dqn_on_nav_is_deterministic_under_a_seed():
    c = config_of("iterations=2", "dqn_budget=30", "dqn_replay=40", "dqn_target_sync=3",
                  "dqn_train_every=1")
    runs = [run_algorithm(Nav(noise=0.0), c[0], 5, "dqn", params=c[1]) for _ in range(2)]
    a, b = ([r.metrics for r in h.records] for h in runs)
    assert a == b
    assert [m["sim_calls"] for m in a] == [30, 60] and [m["transitions"] for m in a] == [30, 30]
    assert [m["updates"] for m in a] == [27, 57]  # one per transition from the 4th on
    assert [m["dataset"] for m in a] == [30, 40]  # the ring is full
    assert all(m["states_generated"] == m["states_explored"] > 0 for m in a)
    assert a[1]["states_explored"] == a[0]["states_explored"] + a[1]["states_new"]
    nets = [h.net for h in runs]
    assert all(np.array_equal(nets[0].params[k], nets[1].params[k]) for k in nets[0].params)
    other = run_algorithm(Nav(noise=0.0), c[0], 6, "dqn", params=c[1])
    assert [r.metrics for r in other.records] != a
