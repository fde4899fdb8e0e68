"""Fetch (Sec. 4.3): fetch's own rules, its kinematics, lattice, rewards and expert.

What every simulator promises (determinism, noise, keys, JIT parity, errors) is in
tests/test_sims_contract.py.
"""

from __future__ import annotations

import math
from functools import cache

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sims import fetch_ik
from sims.errors import SimulatorError
from sims.fetch import (
    ACTIONS,
    AXIS,
    COMPONENTS,
    DELTA,
    DIMS,
    ORIGIN,
    SCALES,
    STEP,
    WEIGHTS,
    Fetch,
)

SETTINGS = settings(max_examples=40, deadline=None, derandomize=True, database=None)


@cache
def sim(noise: float = 0.05) -> Fetch:
    return Fetch(noise=noise)


def starts(seed: int, n: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return np.stack([sim().reset(rng) for _ in range(n)])


# --- naive twins of the kinematics, for the oracle tests ----------------------------------------
def naive_segments_cross(p, q, a, b) -> bool:
    """Whether closed segments pq and ab meet (orientation test)."""
    def orient(u, v, w):
        return np.sign((v[0] - u[0]) * (w[1] - u[1]) - (v[1] - u[1]) * (w[0] - u[0]))
    o1, o2, o3, o4 = orient(p, q, a), orient(p, q, b), orient(a, b, p), orient(a, b, q)
    return bool(o1 != o2 and o3 != o4)


def naive_collides(joints, y, plant) -> bool:
    """The chain hits the plant's grown cylinder (segment in box: an end inside, or an edge
    crossed) or a joint is below the table. Plain Python, one chain."""
    px, py, pr, ph = plant
    if any(z < 0.0 for _, z in joints[1:]):
        return True
    r = pr + fetch_ik.LINK_RADIUS
    if abs(y - py) >= r:
        return False
    w = math.sqrt(r * r - (y - py) ** 2)
    lo, hi = (px - w, 0.0), (px + w, ph + fetch_ik.LINK_RADIUS)
    corners = [(lo[0], lo[1]), (hi[0], lo[1]), (hi[0], hi[1]), (lo[0], hi[1])]
    for p, q in zip(joints[:-1], joints[1:], strict=True):
        if any(lo[0] <= e[0] <= hi[0] and lo[1] <= e[1] <= hi[1] for e in (p, q)):
            return True
        if any(naive_segments_cross(p, q, corners[i], corners[(i + 1) % 4]) for i in range(4)):
            return True
    return False


def test_actions_are_the_papers_in_order():
    assert ACTIONS == ("arm-up", "arm-down", "arm-forward", "arm-backward", "arm-right",
                       "arm-left", "pitch-turn-left", "pitch-turn-right", "yaw-turn-left",
                       "yaw-turn-right")
    assert sim().n_actions == 10


def test_jacobian_matches_central_differences():
    q = np.random.default_rng(0).uniform(fetch_ik.Q_LO, fetch_ik.Q_HI, (20, 7))
    eps = 1e-7
    num = np.stack([(fetch_ik.task_vector(q + eps * e) - fetch_ik.task_vector(q - eps * e))
                    / (2 * eps) for e in np.eye(7)], axis=-1)
    np.testing.assert_allclose(fetch_ik.jacobian(q), num, atol=1e-6)


def test_forward_kinematics_ends_at_the_task_vector():
    q = np.random.default_rng(1).uniform(fetch_ik.Q_LO, fetch_ik.Q_HI, (50, 7))
    j = fetch_ik.forward_kinematics(q)
    np.testing.assert_allclose(j[:, -1], fetch_ik.task_vector(q)[:, :2], atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(np.diff(j, axis=1), axis=-1),
                               np.broadcast_to(fetch_ik.LINKS, (50, 7)), atol=1e-12)


def test_dls_ik_solves_reachable_and_rejects_unreachable_targets():
    rng = np.random.default_rng(2)
    q_true = np.clip(fetch_ik.Q_HOME + rng.normal(0, 0.3, (30, 7)), fetch_ik.Q_LO, fetch_ik.Q_HI)
    q, err = fetch_ik.dls_ik(fetch_ik.task_vector(q_true))
    assert np.all((q >= fetch_ik.Q_LO) & (q <= fetch_ik.Q_HI))
    assert np.mean(err <= fetch_ik.IK_TOL) >= 0.9  # DLS from home: a few may stall
    far = np.array([[1.5, 0.2, 0.0], [0.0, -0.8, 0.0]])  # beyond the 1 m reach, under the base
    assert np.all(fetch_ik.dls_ik(far)[1] > fetch_ik.IK_TOL)


def test_collides_matches_a_naive_twin():
    rng = np.random.default_rng(3)
    plant = sim().plant
    q = rng.uniform(fetch_ik.Q_LO, fetch_ik.Q_HI, (400, 7))
    j = fetch_ik.forward_kinematics(q)
    y = rng.uniform(-0.3, 0.3, 400)
    mine = fetch_ik.collides(j, y, plant)
    theirs = np.array([naive_collides(j[i].tolist(), y[i], plant) for i in range(400)])
    assert mine.any() and not mine.all()
    np.testing.assert_array_equal(mine, theirs)


def test_the_valid_table_is_what_the_kinematics_say():
    f = sim()
    rng = np.random.default_rng(4)
    for s in starts(5, 60):
        q = f.joint_angles(s)
        assert np.all((q >= fetch_ik.Q_LO) & (q <= fetch_ik.Q_HI))
        t = fetch_ik.task_vector(q)
        assert np.abs(t - [f.position(s)[0], f.position(s)[2], f.pitch(s)]).max() <= fetch_ik.IK_TOL
        assert not naive_collides(fetch_ik.forward_kinematics(q).tolist(), f.position(s)[1],
                                  f.plant)
    bad = np.argwhere(~f.valid)[rng.integers(0, (~f.valid).sum(), 30)]
    for ix, iy, iz, ip in bad:
        q = f.q_table[ix, iz, ip]
        ok_ik = f.ik_err[ix, iz, ip] <= fetch_ik.IK_TOL
        hit = naive_collides(fetch_ik.forward_kinematics(q).tolist(), ORIGIN[1] + STEP * iy,
                             f.plant)
        assert not ok_ik or hit


@SETTINGS
@given(seed=st.integers(0, 2**32 - 1), actions=st.lists(st.integers(0, 9), min_size=1,
                                                          max_size=30))
def test_random_action_sequences_stay_valid_and_rewards_are_the_weighted_sum(seed, actions):
    f = sim()
    rng = np.random.default_rng(seed)
    s = f.reset(rng)
    for a in actions:
        s2, r, t = f.step(s, a, rng)
        assert f.is_valid(s2)
        assert 0.0 <= r <= 1.0
        c = f.reward_components(s2)
        assert set(c) == set(COMPONENTS) and all(0.0 <= v <= 1.0 for v in c.values())
        assert r == pytest.approx(sum(w * c[k] for k, w in zip(COMPONENTS, WEIGHTS,
                                                               strict=True)), abs=1e-12)
        assert t == f.is_terminal(s2)
        assert np.abs(s2 - s).sum() <= 1  # one lattice step at most
        s = s2


def test_components_are_monotone_in_their_quantity():
    f = sim(0.0)
    rng = np.random.default_rng(6)
    checked = 0
    for s in starts(7, 150):
        c0, p0 = f.reward_components(s), f.position(s)
        for a in range(10):
            s2, _, _ = f.step(s, a, rng)
            c1, p1 = f.reward_components(s2), f.position(s2)
            dt = np.linalg.norm(p1 - f.target) - np.linalg.norm(p0 - f.target)
            do = np.linalg.norm(p1 - f.centre) - np.linalg.norm(p0 - f.centre)
            # nearer the glass never lowers "target"; farther from the plant never lowers
            # "obstacle"; a smaller |pitch| / |yaw| never lowers its term
            assert np.sign(c1["target"] - c0["target"]) == -np.sign(round(dt, 12))
            assert do <= 1e-12 or c1["obstacle"] >= c0["obstacle"]
            assert do >= -1e-12 or c1["obstacle"] <= c0["obstacle"]
            for k, ang in (("pitch", f.pitch), ("yaw", f.yaw)):
                d = abs(ang(s2)) - abs(ang(s))
                assert np.sign(c1[k] - c0[k]) == -np.sign(round(d, 12))
            checked += 1
    assert checked == 1500


def test_reward_components_by_hand():
    f = sim()
    g = f.goal.copy()
    c = f.reward_components(g)
    assert c["target"] == 1.0 and c["pitch"] == 1.0 and c["yaw"] == 1.0
    assert c["obstacle"] == pytest.approx(min(1.0, np.linalg.norm(f.target - f.centre) / 0.4))
    s = g.copy()
    s[0] -= 2
    s[3] += 1
    s[4] -= 2
    c = f.reward_components(s)
    assert c["target"] == pytest.approx(1 / (1 + 2 * STEP / SCALES[0]))
    assert c["pitch"] == pytest.approx(1 / 2) and c["yaw"] == pytest.approx(1 / 3)


def test_terminal_iff_on_the_glass_upright():
    f = sim()
    assert f.is_terminal(f.goal)
    all_valid = f._start_poses()
    assert not any(f.is_terminal(s) for s in all_valid[::97])
    # the kernel's flag: exactly the goal, among every valid pose and each of its moves
    nxt, _, term = sim(0.0).step_batch(np.repeat(all_valid, 10, 0),
                                       np.tile(np.arange(10), len(all_valid)),
                                       np.random.default_rng(0))
    np.testing.assert_array_equal(term, np.all(nxt == f.goal, axis=1))
    assert term.any()


def test_rejected_moves_stay_put():
    f = sim(0.0)
    rng = np.random.default_rng(8)
    found = 0
    for s in starts(9, 400):
        for a in range(10):
            t = s.copy()
            t[AXIS[a]] += DELTA[a]
            inside = 0 <= t[AXIS[a]] < DIMS[AXIS[a]]
            s2, _, _ = f.step(s, a, rng)
            if inside and f.valid[tuple(t[:4])]:
                np.testing.assert_array_equal(s2, t)
            else:
                np.testing.assert_array_equal(s2, s)
                found += inside
    assert found > 0  # some moves were rejected by IK or collision, not just the lattice


def test_observation_shape_and_distinct_neighbours():
    f = sim()
    s = starts(17, 1)[0]
    o = f.observe_u8(s)
    assert o.shape == f.obs_shape == (3, 32, 32) and o.dtype == np.uint8
    seen = 0
    for a in range(10):  # every valid neighbour, along every axis, looks different
        s2, _, _ = sim(0.0).step(s, a, np.random.default_rng(0))
        if not np.array_equal(s2, s):
            assert not np.array_equal(f.observe_u8(s2), o), ACTIONS[a]
            seen += 1
    assert seen >= 6
    frame = f.render_rgb(s)
    assert frame.shape == (256 + 20, 3 * 256, 3) and frame.dtype == np.uint8


@pytest.mark.parametrize("noise", [0.0, 0.05])
def test_scripted_policy_reaches_the_glass(noise):
    f = Fetch(noise=noise)
    rng = np.random.default_rng(18)
    for _ in range(10):
        s, t, n = f.reset(rng), False, 0
        while not t and n < 120:
            s, r, t = f.step(s, f.expert_action(s), rng)
            n += 1
        assert t and f.is_terminal(s) and r == pytest.approx(f.reward(f.goal))


def test_the_state_space_is_the_valid_lattice():
    f = sim()
    every = f.all_states()
    assert f.n_states == len(every) == int(f.valid.sum()) * int(DIMS[4])
    assert all(f.is_valid(s) for s in every[::501])
    assert len(f.start_states()) == len(every) - 1  # all but the goal
    assert not np.any(np.all(f.start_states() == f.goal, axis=1))
    assert [b[2] for b in f.feature_blocks()] == list(DIMS)


def test_bad_arguments():
    with pytest.raises(SimulatorError, match="noise"):
        Fetch(noise=-0.1)
    with pytest.raises(SimulatorError, match="target must be a valid lattice point"):
        Fetch(target=(0.71, 0.15, 0.10))
    with pytest.raises(SimulatorError, match="obs_size"):
        Fetch(obs_size=8)
