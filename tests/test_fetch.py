"""Fetch simulator (Sec. 4.3): kinematics, validity, rewards, noise, pictures, solvability."""

from __future__ import annotations

import math
from functools import cache

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sims import fetch_ik
from sims.fetch import (
    ACTIONS,
    ANGLE_STEP,
    AXIS,
    COMPONENTS,
    DELTA,
    DIMS,
    ORIGIN,
    SCALES,
    STEP,
    WEIGHTS,
    Fetch,
    _step_batch_kernel,
    _step_one,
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
        before = s.copy()
        s2, r, t = f.step(s, a, rng)
        np.testing.assert_array_equal(s, before)  # step never modifies its input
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


def test_same_seed_same_trajectory_and_branching_is_deterministic():
    f = sim()

    def run(seed):
        rng = np.random.default_rng(seed)
        s, out = f.reset(rng), []
        for a in np.random.default_rng(seed + 1).integers(0, 10, 200):
            s, r, t = f.step(s, a, rng)
            out.append((*s, r, t))
        return out

    assert run(11) == run(11)
    assert run(11) != run(12)
    s = starts(13, 1)[0]
    kids = [f.step(s, 3, np.random.default_rng(5)) for _ in range(2)]
    np.testing.assert_array_equal(kids[0][0], kids[1][0])
    assert kids[0][1:] == kids[1][1:]


def test_noise_rate_is_five_percent():
    """Compare with a noise-free simulator on the same (state, action): the outcome differs
    with probability p_i = noise * m_i / 10, m_i = actions whose outcome differs."""
    f0, f = sim(0.0), sim(0.05)
    rng = np.random.default_rng(14)
    n = 20_000
    pool = f._start_poses()
    states = pool[rng.integers(0, len(pool), n)]
    actions = rng.integers(0, 10, n)
    clean, _, _ = f0.step_batch(states, actions, rng)
    every, _, _ = f0.step_batch(np.repeat(states, 10, 0), np.tile(np.arange(10), n), rng)
    m = (every.reshape(n, 10, 5) != clean[:, None]).any(-1).sum(-1)
    noisy, _, _ = f.step_batch(states, actions, rng)
    observed = int((noisy != clean).any(-1).sum())
    p = 0.05 * m / 10
    expected, sd = p.sum(), math.sqrt((p * (1 - p)).sum())
    assert abs(observed - expected) <= 5 * sd, (observed, expected, sd)


def test_kernel_jitted_and_py_func_agree_exactly():
    f = sim()
    rng = np.random.default_rng(15)
    states = starts(16, 500)
    actions = rng.integers(0, 10, 500)
    u = rng.random((500, 2))
    u[:, 0] *= 0.1  # about half the steps take the noise branch
    outs = []
    for kernel in (_step_batch_kernel, getattr(_step_batch_kernel, "py_func",
                                               _step_batch_kernel)):
        o = (np.empty_like(states), np.empty(500), np.empty(500, np.bool_))
        kernel(states, actions, u, f.noise, AXIS, DELTA, DIMS, f.valid, ORIGIN, STEP,
               ANGLE_STEP, f.target, f.centre, SCALES, WEIGHTS, f.reach_tol, *o)
        outs.append(o)
    for a, b in zip(*outs, strict=True):
        np.testing.assert_array_equal(a, b)
    args = (f.noise, AXIS, DELTA, DIMS, f.valid, ORIGIN, STEP, ANGLE_STEP, f.target, f.centre,
            SCALES, WEIGHTS, f.reach_tol)
    for k in range(0, 500, 7):  # the single-step kernel, both ways, against the batch one
        for kernel in (_step_one, getattr(_step_one, "py_func", _step_one)):
            s, r, t = kernel(states[k], int(actions[k]), u[k, 0], u[k, 1], *args)
            np.testing.assert_array_equal(s, outs[0][0][k])
            assert r == outs[0][1][k] and t == outs[0][2][k]


def test_step_is_one_row_of_step_batch():
    f = sim()
    for k, s in enumerate(starts(19, 40)):
        a = f.step(s, k % 10, np.random.default_rng(k))
        b = f.step_batch(s[None], np.array([k % 10]), np.random.default_rng(k))
        np.testing.assert_array_equal(a[0], b[0][0])
        assert a[1] == b[1][0] and a[2] == b[2][0]


def test_key_is_exact_and_non_negative():
    f = sim()
    pool = f._start_poses()
    keys = f.keys(pool)
    assert keys.dtype == np.int64 and keys.min() >= 0
    assert len(np.unique(keys)) == len(pool)
    assert f.key(pool[123]) == keys[123]


def test_observation_shape_and_distinct_neighbours():
    f = sim()
    s = starts(17, 1)[0]
    o = f.observe_u8(s)
    assert o.shape == f.obs_shape == (3, 32, 32) and o.dtype == np.uint8
    ob = f.observe(s)
    assert ob.dtype == np.float32 and np.array_equal(ob, o.astype(np.float32) / np.float32(255))
    seen = 0
    for a in range(10):  # every valid neighbour, along every axis, looks different
        s2, _, _ = sim(0.0).step(s, a, np.random.default_rng(0))
        if not np.array_equal(s2, s):
            assert not np.array_equal(f.observe_u8(s2), o), ACTIONS[a]
            seen += 1
    assert seen >= 6
    frame = f.render_rgb(s)
    assert frame.ndim == 3 and frame.shape[2] == 3 and frame.dtype == np.uint8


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
