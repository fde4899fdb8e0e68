"""Handover simulator (Sec. 4.4): poses, pymunk contact, branching, rewards, noise, camera."""

from __future__ import annotations

import math
from functools import cache

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sims import handover as ho
from sims import handover_view as view
from sims.handover import (
    ACTIONS,
    BALL_LEVEL,
    BX,
    BY,
    CLOCK,
    COMPONENTS,
    DIMS,
    HEADING,
    HOLDER,
    HX,
    HY,
    L_OPEN,
    LF,
    LH,
    LL,
    PAN,
    R_OPEN,
    RF,
    RH,
    RL,
    SWAY,
    TILT,
    WEIGHTS,
    Handover,
)
from sims.handover_physics import BallContact

SETTINGS = settings(max_examples=40, deadline=None, derandomize=True, database=None)


@cache
def sim(noise: float = 0.05) -> Handover:
    return Handover(noise=noise)


def facing_ball(level_ok=True) -> np.ndarray:
    """The robot 0.5 m in front of the human, facing them, right hand on the ball's line."""
    s = np.zeros(len(DIMS), np.int64)
    s[[BX, BY, HEADING, PAN, TILT]] = 9, 10, 0, 2, 2
    s[[HX, HY, CLOCK, BALL_LEVEL]] = 14, 10, 0, 3  # clock 0: no sway offset
    s[[RF, RL, RH]] = 4, 4, 3 if level_ok else 2  # right hand at (0.26, -0.02, 0.35 / 0.30)
    s[[LF, LL, LH]] = 0, 2, 0
    s[[R_OPEN, L_OPEN]] = 1, 1
    return s


def test_actions_are_the_papers_in_order():
    assert ACTIONS == (
        "body-noop", "body-forward", "body-backward", "body-turn-left", "body-turn-right",
        "head-up", "head-down", "head-right", "head-left", "right-arm-up", "right-arm-down",
        "right-arm-left", "right-arm-right", "right-arm-forward", "right-arm-backward",
        "left-arm-up", "left-arm-down", "left-arm-left", "left-arm-right", "left-arm-forward",
        "left-arm-backward", "open-right-hand", "open-left-hand", "close-right-hand",
        "close-left-hand")


def test_reset_draws_the_documented_start_states():
    h = sim()
    rng = np.random.default_rng(0)
    for _ in range(200):
        s = h.reset(rng)
        assert h.is_valid(s) and not h.is_terminal(s)
        assert 2 <= s[BX] <= 8 and 4 <= s[BY] <= 16 and 13 <= s[HX] <= 16 and 7 <= s[HY] <= 13
        assert 2 <= s[BALL_LEVEL] <= 4 and s[R_OPEN] == s[L_OPEN] == 1


@SETTINGS
@given(seed=st.integers(0, 2**32 - 1), actions=st.lists(st.integers(0, 24), min_size=1,
                                                          max_size=40))
def test_random_action_sequences_stay_valid_and_rewards_are_the_weighted_sum(seed, actions):
    h = sim()
    rng = np.random.default_rng(seed)
    s = h.reset(rng)
    for a in actions:
        before = s.copy()
        s2, r, t = h.step(s, a, rng)
        np.testing.assert_array_equal(s, before)  # step never modifies its input
        assert s2.dtype == np.int64 and s2.shape == h.state_shape
        assert h.is_valid(s2)
        assert s2[CLOCK] == (s[CLOCK] + 1) % 24
        hx, hy = h.human_position(s2)
        assert max(abs(hx / 0.1 - s2[HX]), abs(hy / 0.1 - s2[HY])) <= 1 + 1e-9
        assert 0.0 <= r <= 1.0
        c = h.reward_components(s2)
        assert set(c) == set(COMPONENTS) and all(0.0 <= v <= 1.0 for v in c.values())
        assert r == sum(w * c[k] for k, w in zip(COMPONENTS, WEIGHTS, strict=True))
        assert r == h.reward(s2)
        assert t == (s2[HOLDER] != 0) == h.is_terminal(s2)
        if t:
            break
        s = s2


def test_components_follow_their_distances():
    """Each distance term is 1 / (1 + d / scale) of an independently computed distance, so
    it is monotone; the hand-status terms are open * nearness, or 1 when holding."""
    h = sim(0.0)
    rng = np.random.default_rng(1)
    s = h.reset(rng)
    for a in rng.integers(0, 25, 300):
        s, _, t = h.step(s, a, rng)
        if t:
            s = h.reset(rng)
        c = h.reward_components(s)
        x, y, th = 0.1 * s[BX], 0.1 * s[BY], s[HEADING] * math.pi / 4
        hx, hy = h.human_position(s)
        ball = (hx - 0.25, hy, 0.20 + 0.05 * s[BALL_LEVEL])
        assert c["robot"] == pytest.approx(1 / (1 + math.hypot(ball[0] - x, ball[1] - y) / 0.5))
        for side, key, (f, l, z) in ((0, "right", (RF, RL, RH)), (1, "left", (LF, LL, LH))):
            fw, lat, hz = ho.hand_offset(side, s[f], s[l], s[z])
            hand = (x + math.cos(th) * fw - math.sin(th) * lat,
                    y + math.sin(th) * fw + math.cos(th) * lat, hz)
            near = 1 / (1 + math.dist(hand, ball) / 0.1)
            assert c[f"{key}_hand"] == pytest.approx(near)
            is_open = s[R_OPEN] if side == 0 else s[L_OPEN]
            assert c[f"{key}_open"] == pytest.approx(near * is_open)


def test_camera_model_by_hand():
    cam = view.camera(0.0, 0.0, 0.0, 0.0)  # at (0, 0, HEAD_Z) looking along +x, level
    z = view.HEAD_Z
    assert view.project(cam, (2.0, 0.0, z)) == pytest.approx((0.0, 0.0, 2.0))
    assert view.project(cam, (1.0, -1.0, z)) == pytest.approx((1.0, 0.0, 1.0))  # 45 deg right
    assert view.project(cam, (1.0, 0.0, z + 0.5)) == pytest.approx((0.0, 0.5, 1.0))
    assert view.project(cam, (-1.0, 0.0, z))[2] < 0  # behind: unseen
    tilted = view.camera(0.0, 0.0, math.pi / 2, math.radians(30))  # facing +y, 30 deg down
    d = 1.0
    p = (0.0, d * math.cos(math.radians(30)), z - d * math.sin(math.radians(30)))
    assert view.project(tilted, p) == pytest.approx((0.0, 0.0, 1.0))
    # the reward's camera term: 1 / (1 + |(x_n, y_n)|), and 0 behind the camera
    h = sim()
    s = facing_ball()
    w = h._world(s.tolist())
    xn, yn, depth = view.project(w["camera"], w["ball"])
    assert depth > 0 and h.reward_components(s)["camera"] == pytest.approx(
        1 / (1 + math.hypot(xn, yn)))
    s[HEADING] = 4  # facing away
    assert h.reward_components(s)["camera"] == 0.0


def test_pymunk_contact_rules():
    c = BallContact()
    ball, near, far = (1.0, 1.0), (1.06, 1.0), (1.2, 1.0)
    assert c.closed_touching(ball, 3, (near, far), (3, 3), (True, True)) == (True, False)
    assert c.closed_touching(ball, 3, (near, far), (3, 3), (False, True)) == (False, False)
    assert c.closed_touching(ball, 3, (near, near), (2, 3), (True, True)) == (False, True)
    assert c.closed_touching(ball, 3, (far, far), (3, 3), (True, True)) == (False, False)
    # the cached space keeps nothing: the first question again, same answer
    assert c.closed_touching(ball, 3, (near, far), (3, 3), (True, True)) == (True, False)


def test_a_closed_hand_touching_the_ball_takes_it():
    h = sim(0.0)
    rng = np.random.default_rng(2)
    s = facing_ball()
    assert not h.is_terminal(s)
    s1, _, t = h.step(s, 0, rng)  # open hand on the ball: nothing happens
    assert not t and s1[HOLDER] == 0
    s2, r, t = h.step(s1, ACTIONS.index("close-right-hand"), rng)
    assert t and s2[HOLDER] == 1 and h.reward_components(s2)["right_open"] == 1.0
    low = facing_ball(level_ok=False)  # same place, one height level too low
    s3, _, t = h.step(low, ACTIONS.index("close-right-hand"), rng)
    assert not t and s3[HOLDER] == 0
    s4, _, t = h.step(s3, ACTIONS.index("right-arm-up"), rng)  # a closed hand moves onto it
    assert t and s4[HOLDER] == 1


def test_branching_from_one_state_gives_identical_children():
    h = sim()
    s = facing_ball()
    s[R_OPEN] = 0
    s[RF] = 2
    a = ACTIONS.index("right-arm-forward")
    first = [h.step(s, a, np.random.default_rng(7)) for _ in range(2)]
    other = h.reset(np.random.default_rng(3))
    for b in range(25):  # use the cached space for other states in between
        h.step(other, b, np.random.default_rng(b))
    first.append(h.step(s, a, np.random.default_rng(7)))
    for kid in first[1:]:
        np.testing.assert_array_equal(kid[0], first[0][0])
        assert kid[1:] == first[0][1:]


def test_same_seed_same_trajectory():
    h = sim()

    def run(seed):
        rng = np.random.default_rng(seed)
        s, out = h.reset(rng), []
        for a in np.random.default_rng(seed + 1).integers(0, 25, 150):
            s, r, t = h.step(s, a, rng)
            out.append((*s.tolist(), r, t))
            if t:
                s = h.reset(rng)
        return out

    assert run(4) == run(4)
    assert run(4) != run(5)


def test_noise_rate_is_five_percent():
    """Compare with a noise-free simulator: p_i = noise * m_i / 25, m_i = actions whose
    noise-free outcome differs from a_i's (the human's schedule is deterministic)."""
    h0, h = sim(0.0), sim(0.05)
    rng = np.random.default_rng(8)
    n, observed, p = 1500, 0, []
    s = h.reset(rng)
    for _ in range(n):
        a = int(rng.integers(25))
        outcomes = [h0.step(s, b, rng)[0] for b in range(25)]
        m = sum(not np.array_equal(o, outcomes[a]) for o in outcomes)
        noisy, _, _ = h.step(s, a, rng)
        observed += not np.array_equal(noisy, outcomes[a])
        p.append(0.05 * m / 25)
        s = outcomes[int(rng.integers(25))]
        if h.is_terminal(s):
            s = h.reset(rng)
    p = np.array(p)
    expected, sd = p.sum(), math.sqrt((p * (1 - p)).sum())
    assert abs(observed - expected) <= 5 * sd, (observed, expected, sd)


def test_key_is_exact_and_non_negative():
    h = sim()
    rng = np.random.default_rng(9)
    states = np.stack([rng.integers(0, d, 5000) for d in DIMS], axis=1)
    keys = h.keys(states)
    assert keys.dtype == np.int64 and keys.min() >= 0
    top = np.array(DIMS, np.int64) - 1
    assert h.key(top) == math.prod(DIMS) - 1 < 2**63  # mixed radix: the largest digit string
    uniq = {tuple(s) for s in states.tolist()}
    assert len(np.unique(keys)) == len(uniq)
    assert h.key(states[17]) == keys[17]


def test_observation_shape_and_different_states_look_different():
    h = sim()
    s = facing_ball()
    s[RF] = 2  # the right hand in view, not hidden behind the ball
    o = h.observe_u8(s)
    assert o.shape == h.obs_shape == (3, 32, 32) and o.dtype == np.uint8
    assert np.array_equal(h.observe(s), o.astype(np.float32) / np.float32(255))
    for i, v in ((HEADING, 1), (TILT, 0), (PAN, 3), (R_OPEN, 0), (RF, 1), (BX, 8)):
        t = s.copy()
        t[i] = v
        assert not np.array_equal(h.observe_u8(t), o), i
    away = s.copy()
    away[[HEADING, RF, RH, LF, LH]] = 4, 0, 0, 0, 0  # nothing in view: only the horizon moves
    views = [h.observe_u8(np.where(np.arange(len(DIMS)) == TILT, t, away)) for t in range(5)]
    floor_rows = [int((v[0, :, 16] == view.FLOOR[0]).sum()) for v in views]
    assert floor_rows == sorted(floor_rows) and floor_rows[0] < floor_rows[-1]
    frame = h.render_rgb(s)
    assert frame.ndim == 3 and frame.shape[2] == 3 and frame.dtype == np.uint8


@pytest.mark.parametrize("noise", [0.0, 0.05])
def test_scripted_policy_takes_the_ball(noise):
    h = Handover(noise=noise)
    rng = np.random.default_rng(10)
    for _ in range(8):
        s, t, n = h.reset(rng), False, 0
        while not t and n < 150:
            s, _, t = h.step(s, h.expert_action(s), rng)
            n += 1
        assert t and s[HOLDER] in (1, 2)


def test_sway_schedule_moves_a_little():
    assert len(SWAY) * ho.SWAY_HOLD == DIMS[CLOCK]
    assert all(max(abs(dx), abs(dy)) <= 1 for dx, dy in SWAY)
    steps = [max(abs(a[0] - b[0]), abs(a[1] - b[1])) for a, b in zip(SWAY, SWAY[1:] + SWAY[:1],
                                                                    strict=True)]
    assert max(steps) == 1
