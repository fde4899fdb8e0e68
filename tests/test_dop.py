"""Algorithm 1 end to end on a tiny config."""

import numpy as np
import pytest

from refdop import config as cfg
from refdop.algorithms.dop import DOPLearner
from refdop.experiment.harness import run_algorithm, run_dop
from refdop.search import QRows, Search, SearchParams
from refdop.seeding import make_streams
from sims.nav import Nav

TINY = cfg.with_overrides(cfg.preset("nav"), ["iterations=2", "T=2", "noise=0.0"])


@pytest.fixture(scope="module")
def history():
    return run_dop(Nav(noise=0.0), TINY, seed=3)


def test_dataset_grows_by_h_transitions_per_search_call(history):
    data = history.dataset
    per_iter = [r.metrics["transitions"] for r in history.records]
    assert [r.metrics["dataset"] for r in history.records] == list(np.cumsum(per_iter))
    # T = 2 calls per iteration, H = 4 executed transitions each, fewer only at a goal
    if data.terminals.any():  # a descent that reaches the goal stops there
        assert len(data) < 16
    else:
        assert per_iter == [8, 8] and len(data) == 16


def test_every_transition_follows_the_simulator(history):
    sim = Nav(noise=0.0)
    d = history.dataset
    rng = np.random.default_rng(0)
    for k in range(len(d)):
        s2, r, t = sim.step(d.states[k], int(d.actions[k]), rng)
        assert np.array_equal(s2, d.next_states[k])
        assert r == d.rewards[k] and t == d.terminals[k]
        assert np.array_equal(d.obs_u8[k], sim.observe_u8(d.states[k]))
        assert np.array_equal(d.next_obs_u8[k], sim.observe_u8(d.next_states[k]))


def test_lambda_follows_the_schedule(history):
    c = cfg.with_overrides(TINY, ["iterations=4", "lambda_step=0.1"])
    h = run_algorithm(Nav(noise=0.0), c, seed=0, algo="random-uct")
    assert [r.metrics["lam"] for r in h.records] == pytest.approx([0.5, 0.6, 0.7, 0.8])
    assert [r.metrics["lam"] for r in history.records] == [0.5, 0.55]


def test_policy_is_the_argmax_of_the_updated_network(history):
    sim = Nav(noise=0.0)
    rng = np.random.default_rng(1)
    states = np.stack([sim.reset(rng) for _ in range(30)])
    obs = sim.observe_batch_u8(states).astype(np.float32) / np.float32(255)
    q = history.net.q_values(obs)
    assert np.array_equal(history.policy.act(states), np.argmax(q, axis=1))
    # and pi^I is a frozen copy: same weights, another object
    assert history.policy.net is not history.net
    for k, v in history.net.params.items():
        assert np.array_equal(history.policy.net.params[k], v)


def _learner(*overrides):
    sim = Nav()
    c = cfg.with_overrides(cfg.preset("nav"), list(overrides))
    learner = DOPLearner(sim, c, None, make_streams(0), None)
    rng = np.random.default_rng(5)
    for _ in range(6):  # 24 transitions from searches with the untrained network
        learner.aggregate(learner_search(sim, learner, c, rng).executed)
    return learner, c, learner.data.all()


def test_update_moves_q_toward_the_td_targets():
    """With gamma = 0 the targets of Eq. 1 are the rewards, constants: UPDATE must fit them."""
    learner, c, full = _learner("gamma=0.0", "passes=20")
    net = learner.net
    assert np.array_equal(net.td_targets(full, 0.0, c.terminal)[~full.terminals],
                          full.rewards[~full.terminals])
    before, _ = net.td_loss_and_grads(full, 0.0, c.terminal)
    learner.update(1)
    after, _ = net.td_loss_and_grads(full, 0.0, c.terminal)
    assert after < 0.2 * before, (before, after)


def test_update_lowers_the_td_loss_on_the_dataset():
    """With the paper's gamma the targets move with Q (bootstrapping): the TD loss on
    D^{0:i}, re-evaluated after UPDATE, still falls. Measured 0.085 -> 0.0076 (50 passes);
    a single pass is a single Adam step on these 24 transitions and can overshoot."""
    learner, c, full = _learner("passes=50")
    before, _ = learner.net.td_loss_and_grads(full, c.gamma, c.terminal)
    learner.update(1)
    after, _ = learner.net.td_loss_and_grads(full, c.gamma, c.terminal)
    assert after < 0.7 * before, (before, after)


def learner_search(sim, learner, c, rng):
    search = Search(sim, "admissible", SearchParams.from_config(c))
    q = QRows(learner.q_fn, sim.n_actions, sim)
    return search.run(sim.reset(rng), 0.5, rng, q=q, rollout="q")


@pytest.mark.benchmark
def test_update_per_step_and_greedy_pi0_run():
    c = cfg.with_overrides(TINY, ["update=step", "pi0=greedy", "dataset_rollouts=true"])
    h = run_dop(Nav(noise=0.0), c, seed=1)
    assert len(h.records) == 2
    assert h.records[-1].metrics["dataset"] > 16  # roll-out transitions aggregated too
    assert h.records[-1].metrics["loss"] is not None


@pytest.mark.parametrize("task", ["nav", "handover"])
def test_planning_q_is_the_same_with_or_without_kept_images(task):
    """The planner's Q rows read images kept by state (sim.cache_images: handover) or
    rendered anew (nav): the rows are the network's on those states either way."""
    import sims
    from refdop.agent.policy import CachedObserver, QPolicy

    sim = sims.make(task)
    c = cfg.preset(task)
    learner = DOPLearner(sim, c, None, make_streams(0), None)
    learner.next_policy()
    q_fn, rollout = learner.planning()
    assert isinstance(learner._observer, CachedObserver) == sim.cache_images
    assert sim.cache_images == (task != "nav")
    rng = np.random.default_rng(3)
    states = np.stack([sim.reset(rng) for _ in range(5)])
    kept = QPolicy(learner.previous.net, sim, observe=CachedObserver(sim))
    for _ in range(2):  # the second call reads whatever was kept
        assert np.array_equal(q_fn(states), kept.q(states))
        assert np.array_equal(q_fn(states), QPolicy(learner.previous.net, sim).q(states))
