"""D^{0:i} = D^i U D^{0:i-1} (Sec. 3.1, Alg. 1 line 3) and its mini-batches.

Each transition carries a unique id (in its action and its state) so that tests can
see exactly what was stored and what each pass visited.
"""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import sims
from refdop.agent.dataset import Dataset
from refdop.errors import RefdopError
from refdop.nn.images import to_float_obs

SETTINGS = settings(max_examples=25, deadline=None, derandomize=True)
OBS = (1, 4, 4)


def chunk(start, K, rng=None):
    """K transitions with ids start .. start+K-1 (action = state[0] = id)."""
    rng = rng or np.random.default_rng(start)
    ids = np.arange(start, start + K)
    states = np.stack([ids, ids + 1], axis=1) if K else np.empty((0, 2), np.int64)
    obs = rng.integers(0, 256, (K, *OBS), dtype=np.uint8)
    nxt = rng.integers(0, 256, (K, *OBS), dtype=np.uint8)
    return (states, obs, ids, ids / 7.0, states + 100, nxt, ids % 3 == 0)


def filled(sizes, capacity=2):
    ds, start, added = Dataset(OBS, (2,), np.int64, capacity=capacity), 0, []
    for K in sizes:
        c = chunk(start, K)
        ds.add_batch(*c)
        added.append(c)
        start += K
    return ds, added


@SETTINGS
@given(st.lists(st.integers(0, 9), max_size=8), st.integers(1, 5))
def test_aggregation_keeps_everything_in_order(sizes, capacity):
    ds, added = filled(sizes, capacity)
    n = sum(sizes)
    assert len(ds) == n and ds.capacity >= n
    np.testing.assert_array_equal(ds.actions, np.arange(n))  # nothing dropped or duplicated
    if n:
        cat = [np.concatenate([c[j] for c in added]) for j in range(7)]
        for j, name in enumerate(("states", "obs_u8", "actions", "rewards", "next_states",
                                  "next_obs_u8", "terminals")):
            np.testing.assert_array_equal(getattr(ds, name), cat[j], err_msg=name)
    assert ds.obs_u8.dtype == np.uint8 and ds.obs_u8.shape == (n, *OBS)


def test_growth_doubles_and_keeps_data():
    ds, _ = filled([1], capacity=1)
    assert ds.capacity == 1
    ds.add_batch(*chunk(1, 1))
    assert ds.capacity == 2
    ds.add_batch(*chunk(2, 5))
    assert ds.capacity == 8 and len(ds) == 7
    np.testing.assert_array_equal(ds.actions, np.arange(7))
    np.testing.assert_array_equal(ds.states[:, 1], np.arange(7) + 1)


@SETTINGS
@given(st.integers(1, 40), st.integers(1, 12), st.integers(1, 3), st.integers(0, 2**31))
def test_each_pass_visits_each_transition_once(n, batch_size, passes, seed):
    ds, _ = filled([n])
    batches = list(ds.batches(batch_size, np.random.default_rng(seed), passes=passes))
    per_pass = -(-n // batch_size)
    assert len(batches) == passes * per_pass
    for p in range(passes):
        chunk_ = batches[p * per_pass:(p + 1) * per_pass]
        sizes = [len(b) for b in chunk_]
        assert sizes[:-1] == [batch_size] * (per_pass - 1)
        assert sizes[-1] == n - batch_size * (per_pass - 1)
        ids = np.concatenate([b.actions for b in chunk_])
        np.testing.assert_array_equal(np.sort(ids), np.arange(n))


def test_batches_hold_the_right_rows_in_the_right_types():
    ds, _ = filled([13])
    for b in ds.batches(4, np.random.default_rng(0)):
        i = b.actions
        assert b.obs.dtype == np.float32 and b.next_obs.dtype == np.float32
        assert b.actions.dtype == np.int64 and b.rewards.dtype == np.float64
        assert b.terminals.dtype == bool
        np.testing.assert_array_equal(b.obs, to_float_obs(ds.obs_u8[i]))
        np.testing.assert_array_equal(b.next_obs, to_float_obs(ds.next_obs_u8[i]))
        np.testing.assert_array_equal(b.rewards, i / 7.0)
        np.testing.assert_array_equal(b.terminals, i % 3 == 0)
    every = ds.all()
    np.testing.assert_array_equal(every.actions, np.arange(13))
    np.testing.assert_array_equal(every.obs, to_float_obs(ds.obs_u8))


def test_order_is_seeded():
    ds, _ = filled([30])

    def order(seed):
        return np.concatenate([b.actions for b in ds.batches(8, np.random.default_rng(seed),
                                                               passes=2)])

    np.testing.assert_array_equal(order(1), order(1))
    assert not np.array_equal(order(1), order(2))
    assert not np.array_equal(order(1)[:30], order(1)[30:])  # a new permutation each pass


def test_nav_observations_round_trip_bit_for_bit():
    sim = sims.make("nav")
    rng = np.random.default_rng(0)
    states = np.stack([sim.reset(rng) for _ in range(5)])
    actions = rng.integers(0, sim.n_actions, 5)
    nxt, rewards, terms = sim.step_batch(states, actions, rng)
    ds = Dataset(sim.obs_shape, sim.state_shape, sim.state_dtype)
    ds.add_batch(states, sim.observe_batch_u8(states), actions, rewards, nxt,
                 sim.observe_batch_u8(nxt), terms)
    b = ds.all()
    np.testing.assert_array_equal(b.obs, np.stack([to_float_obs(sim.observe_u8(s))
                                                   for s in states]))
    np.testing.assert_array_equal(b.next_obs, np.stack([to_float_obs(sim.observe_u8(s))
                                                        for s in nxt]))
    assert b.obs.dtype == np.float32
    np.testing.assert_array_equal(ds.states, states)
    image, state = int(np.prod(sim.obs_shape)), int(np.prod(sim.state_shape)) * 8
    assert ds.memory_per_transition() == 2 * image + 2 * state + 8 + 8 + 1


def test_memory_per_transition_is_the_documented_number():
    assert Dataset((1, 32, 32), (6,), np.int64).memory_per_transition() == 2161
    assert Dataset((3, 32, 32), (6,), np.int64).memory_per_transition() == 6257


def test_views_are_read_only_and_empty_is_fine():
    ds, _ = filled([0, 3])
    with pytest.raises(ValueError):
        ds.actions[0] = 5
    empty = Dataset(OBS, (2,), np.int64)
    assert list(empty.batches(4, np.random.default_rng(0))) == []
    assert len(empty.all()) == 0 and empty.all().obs.shape == (0, *OBS)


@pytest.mark.parametrize("which, value, match", [
    (1, np.zeros((2, *OBS), np.float32), "obs_u8 must be uint8"),
    (1, np.zeros((2, 1, 4, 5), np.uint8), r"obs_u8 must have shape \(2, 1, 4, 4\)"),
    (2, np.array([0, -1]), "actions must be >= 0"),
    (2, np.array([0.0, 1.0]), "actions must be castable to int64"),
    (3, np.array([0.0, np.nan]), "rewards must be finite"),
    (6, np.array([0.5, 1.0]), "terminals must be bool"),
    (0, np.zeros((2, 2), np.float64), "states must be castable to int64"),
])
def test_bad_batches_raise_one_line_errors(which, value, match):
    ds = Dataset(OBS, (2,), np.int64)
    args = list(chunk(0, 2))
    args[which] = value
    with pytest.raises(RefdopError, match=match) as e:
        ds.add_batch(*args)
    assert "\n" not in str(e.value) and len(ds) == 0


def test_bad_arguments_raise():
    with pytest.raises(RefdopError, match="capacity"):
        Dataset(OBS, (2,), np.int64, capacity=0)
    ds, _ = filled([3])
    with pytest.raises(RefdopError, match="batch_size"):
        next(ds.batches(0, np.random.default_rng(0)))
    with pytest.raises(RefdopError, match="rng"):
        next(ds.batches(2, 0))
