"""Handover (Sec. 4.4): the handover's own rules, its reach, contact, rewards and expert.

The kernel (sims.handover_model) decides every contact; pymunk (sims.handover_physics)
is the reference it is held to here, on random states and on discs that exactly touch,
fed the kernel's own world positions. What every simulator promises (determinism,
noise, keys, JIT parity on random transitions, errors) is in tests/test_sims_contract.py.
"""

from __future__ import annotations

import math
from fractions import Fraction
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
from sims.handover_model import norm3, touches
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
        s2, r, t = h.step(s, a, rng)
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


def _camera(x, y, yaw, tau):
    return view.camera_frame(x, y, math.cos(yaw), math.sin(yaw), math.cos(tau), math.sin(tau),
                             view.HEAD_Z)


def _project(cam, p):
    return view.project(cam, p, view.TAN_HALF, view.NEAR)


def test_camera_model_by_hand():
    cam = _camera(0.0, 0.0, 0.0, 0.0)  # at (0, 0, HEAD_Z) looking along +x, level
    z = view.HEAD_Z
    assert _project(cam, (2.0, 0.0, z)) == pytest.approx((0.0, 0.0, 2.0))
    assert _project(cam, (1.0, -1.0, z)) == pytest.approx((1.0, 0.0, 1.0))  # 45 deg right
    assert _project(cam, (1.0, 0.0, z + 0.5)) == pytest.approx((0.0, 0.5, 1.0))
    assert _project(cam, (-1.0, 0.0, z))[2] < 0  # behind: unseen
    tilted = _camera(0.0, 0.0, math.pi / 2, math.radians(30))  # facing +y, 30 deg down
    d = 1.0
    p = (0.0, d * math.cos(math.radians(30)), z - d * math.sin(math.radians(30)))
    assert _project(tilted, p) == pytest.approx((0.0, 0.0, 1.0))
    # the reward's camera term: 1 / (1 + |(x_n, y_n)|), and 0 behind the camera
    h = sim()
    s = facing_ball()
    w = h.world(s)
    np.testing.assert_allclose(w["camera"], _camera(0.9, 1.0, 0.0, math.radians(20)),
                               atol=1e-15)
    xn, yn, depth = _project(w["camera"], w["ball"])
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


# --- the kernel's contact decisions against pymunk's ------------------------------------------
M2 = (ho.BALL_RADIUS + ho.HAND_RADIUS) ** 2


def pymunk_holder(h, contact, after: np.ndarray) -> np.ndarray:
    """For each post-action state (holder still 0), who takes the ball by pymunk's rule,
    fed the kernel's world positions (Handover.worlds): 0 nobody, 1 right, 2 left."""
    out = np.zeros(len(after), np.int64)
    for k, (s, w) in enumerate(zip(after.tolist(), h.worlds(after), strict=True)):
        right, left = contact.closed_touching(
            w["ball"][:2], s[BALL_LEVEL], [hand[:2] for hand in w["hands"]], (s[RH], s[LH]),
            (s[R_OPEN] == 0, s[L_OPEN] == 0))
        out[k] = 1 if right else 2 if left else 0
    return out


def decisions(states, actions):
    """(the kernel's holder after a noise-free step, pymunk's) for pre-states held by the
    human. The contact is the step's last change, so the post-action state is the next
    state with its holder set back to 0."""
    h = sim(0.0)
    nxt, _, term = h.step_batch_uniforms(states, actions, np.full((len(states), 2), 0.5))
    assert np.array_equal(term, nxt[:, HOLDER] != 0)
    after = nxt.copy()
    after[:, HOLDER] = 0
    return nxt[:, HOLDER], pymunk_holder(h, BallContact(), after)


def random_near_states(n: int, seed: int) -> np.ndarray:
    """n valid pre-states by the human: the body 0.45 to 0.7 m from the human's base,
    mostly facing them, hands anywhere in reach and often at the ball's level, each hand
    closed with probability 3/4, any clock (rejection sampling, vectorised)."""
    rng = np.random.default_rng(seed)
    m = 4 * n
    s = np.zeros((m, len(DIMS)), np.int64)
    s[:, HX], s[:, HY] = rng.integers(13, 17, m), rng.integers(7, 14, m)
    s[:, BX], s[:, BY] = s[:, HX] - rng.integers(4, 7, m), s[:, HY] + rng.integers(-3, 4, m)
    dx, dy = s[:, HX] - s[:, BX], s[:, HY] - s[:, BY]
    facing = np.array([ho.DIRS.index((a, b)) for a, b in zip(np.sign(dx), np.sign(dy),
                                                             strict=True)])
    s[:, HEADING] = np.where(rng.random(m) < 0.8, facing, rng.integers(0, 8, m))
    s[:, PAN], s[:, TILT] = rng.integers(0, 5, m), rng.integers(0, 5, m)
    s[:, CLOCK], s[:, BALL_LEVEL] = rng.integers(0, 24, m), rng.integers(0, 6, m)
    for i in (RF, RL, LF, LL):
        s[:, i] = rng.integers(0, DIMS[i], m)
    for i in (RH, LH):
        s[:, i] = np.where(rng.random(m) < 0.5, s[:, BALL_LEVEL], rng.integers(0, 6, m))
    s[:, R_OPEN], s[:, L_OPEN] = rng.random(m) < 0.25, rng.random(m) < 0.25
    reach = np.array(ho.REACH)
    ok = ((s[:, BX] >= 2) & (s[:, BY] >= 2) & (s[:, BY] <= 18)
          & (0.1 * np.sqrt(dx * dx + dy * dy) >= ho.MIN_HUMAN_DISTANCE)
          & reach[0, s[:, RF], s[:, RL], s[:, RH]] & reach[1, s[:, LF], s[:, LL], s[:, LH]])
    out = s[ok][:n]
    h = sim()
    assert len(out) == n and all(h.is_valid(x) for x in out[:: max(1, n // 200)])
    return out


def test_contact_decisions_are_pymunks_on_random_states():
    """8,000 random states by the human and random actions (arm moves, hands closing):
    the kernel takes the ball exactly when pymunk says a closed hand touches it, right
    hand first."""
    states = random_near_states(8000, 0)
    actions = np.random.default_rng(1).integers(0, 25, len(states))
    kernel, ref = decisions(states, actions)
    np.testing.assert_array_equal(kernel, ref)
    assert (ref == 1).sum() >= 100 and (ref == 2).sum() >= 100 and (ref == 0).sum() >= 4000


def _hand_ball_d2(c, heading: int, side: int):
    """Squared horizontal hand-ball distance after a noop step, in the step's own doubles,
    over every body cell (bx, by), hand lattice (f, l), human base (hx, hy) and sway k:
    d2 [bx 17, by 17, f 6, l 5, hx 4, hy 7, k 8]."""
    co, sn, offsets = c.cos_heading[heading], c.sin_heading[heading], c.offsets
    cells = np.arange(2, 19)
    x, y = (c.cell * cells)[:, None, None, None], (c.cell * cells)[None, :, None, None]
    f, lat = offsets[side, :, :, 0, 0][None, None], offsets[side, :, :, 0, 1][None, None]
    hand_x, hand_y = x + co * f - sn * lat, y + sn * f + co * lat
    sway = np.array(ho.SWAY)
    bx = c.cell * (np.arange(13, 17)[:, None, None] + sway[None, None, :, 0]) + c.ball_ahead
    by = c.cell * (np.arange(7, 14)[None, :, None] + sway[None, None, :, 1])
    dx = hand_x[..., None, None, None] - bx
    dy = hand_y[..., None, None, None] - by
    return dx * dx + dy * dy


def _state(bx, by, heading, hx, hy, k, level, hands, closed):
    """A pre-state whose noop step lands on clock 3k (sway k); hands ((f, l, h), (f, l, h))."""
    s = np.zeros(18, np.int64)
    s[[BX, BY, HEADING, PAN, HX, HY, CLOCK, BALL_LEVEL]] = \
        bx, by, heading, 2, hx, hy, (3 * k - 1) % 24, level
    for side in range(2):
        s[list(ho.HANDS[side])] = hands[side]
        s[ho.OPEN[side]] = 0 if closed[side] else 1
    return s


@cache
def touching_states() -> np.ndarray:
    """Every valid pre-state whose closed hand touches the ball exactly after a noop (in
    real numbers: the axis-aligned headings put hand and ball on a 0.01 m grid), one
    closed hand at a time."""
    h, states = sim(), []
    reach = np.array(ho.REACH)
    for heading in (0, 2, 4, 6):
        for side in range(2):
            d2 = _hand_ball_d2(h.jit_kernels(), heading, side)
            for bi, bj, f, lat, hi, hj, k in zip(*np.nonzero(np.abs(d2 - M2) < 1e-12),
                                                 strict=True):
                bx, by, hx, hy = bi + 2, bj + 2, hi + 13, hj + 7
                if 0.1 * math.sqrt((bx - hx) ** 2 + (by - hy) ** 2) < ho.MIN_HUMAN_DISTANCE:
                    continue
                for level in range(6):
                    if reach[side, f, lat, level] and reach[1 - side, 0, 2, 0]:
                        hands = [(0, 2, 0), (0, 2, 0)]
                        hands[side] = (f, lat, level)
                        states.append(_state(bx, by, heading, hx, hy, k, level, hands,
                                             (side == 0, side == 1)))
    states = np.stack(states)
    assert all(h.is_valid(s) for s in states[::50])
    return states


def test_exactly_touching_discs_are_decided_as_pymunk_decides():
    """The strict inequality at the exact touch: the doubles land on either side of it,
    and the kernel decides each state as pymunk does."""
    states = touching_states()
    kernel, ref = decisions(states, np.zeros(len(states), np.int64))
    np.testing.assert_array_equal(kernel, ref)
    assert len(states) > 1000 and 100 < (ref != 0).sum() < len(states) - 100


def test_right_hand_takes_when_both_touch():
    h = sim()
    right, left = (_hand_ball_d2(h.jit_kernels(), 0, side) < M2 - 1e-9 for side in range(2))
    found = 0
    for bi, bj, hi, hj, k in zip(*np.nonzero(right.any(axis=(2, 3)) & left.any(axis=(2, 3))),
                                 strict=True):
        fr, lr = np.argwhere(right[bi, bj, :, :, hi, hj, k])[0]
        fl, ll = np.argwhere(left[bi, bj, :, :, hi, hj, k])[0]
        for level in range(6):
            s = _state(bi + 2, bj + 2, 0, hi + 13, hj + 7, k, level,
                       ((fr, lr, level), (fl, ll, level)), (True, True))
            if not h.is_valid(s):
                continue
            s2, _, t = sim(0.0).step(s, 0, np.random.default_rng(0))
            after = s2.copy()
            after[HOLDER] = 0
            w = h.world(after)  # the ball still at the human's grip
            both = BallContact().closed_touching(w["ball"][:2], level,
                                                 [p[:2] for p in w["hands"]], (level, level),
                                                 (True, True))
            assert both == (True, True) and s2[HOLDER] == 1 and t
            found += 1
    assert found >= 10


def _fma_sum(dx, dy, fused_x: bool) -> float:
    """dx^2 + dy^2 with one of the products fused into the sum (one rounding)."""
    if fused_x:
        return float(Fraction(dx) * Fraction(dx) + Fraction(dy * dy))
    return float(Fraction(dx * dx) + Fraction(dy) * Fraction(dy))


def test_contact_rule_is_pymunks_to_the_last_bit():
    """Discs within a few ulps of touching, chosen where an fma-contracted sum would
    decide otherwise: the kernel's `touches` agrees with pymunk every time; plus the
    exact touch, other layers and open hands."""
    c, contact, rng = sim().jit_kernels(), BallContact(), np.random.default_rng(3)
    m = ho.BALL_RADIUS + ho.HAND_RADIUS
    probes = [((0.0, 0.0), (m, 0.0)), ((0.0, 0.0), (math.nextafter(m, 0.0), 0.0))]
    while len(probes) < 300:
        k = 20_000  # candidates in numpy; only sums within an ulp or two can flip
        t, r = rng.uniform(0, 2 * math.pi, k), m * (1 + rng.uniform(-4e-16, 4e-16, k))
        ball = rng.uniform(-2, 2, (k, 2))
        hand = ball + r[:, None] * np.stack([np.cos(t), np.sin(t)], 1)
        d = hand - ball
        close = np.abs(d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1] - M2) <= 4 * math.ulp(M2)
        for j in np.flatnonzero(close):
            dx, dy = float(d[j, 0]), float(d[j, 1])
            plain = dx * dx + dy * dy < M2
            if (plain != (_fma_sum(dx, dy, True) < M2)
                    or plain != (_fma_sum(dx, dy, False) < M2)) and len(probes) < 300:
                probes.append((tuple(ball[j].tolist()), tuple(hand[j].tolist())))
    hits = 0
    for ball, hand in probes:
        got = contact.closed_touching(ball, 3, (hand, (9.0, 9.0)), (3, 3), (True, True))[0]
        assert got == touches(c, np.array(ball), 3, np.array(hand), 3, True)
        hits += got
    assert not touches(c, np.zeros(2), 3, np.array([m, 0.0]), 3, True)  # touching: no take
    assert 50 < hits < len(probes) - 50
    for layer, hand_layer, closed in ((2, 3, True), (2, 2, False), (0, 5, True)):
        got = contact.closed_touching((0.5, 0.5), layer, ((0.52, 0.5), (9.0, 9.0)),
                                      (hand_layer, 0), (closed, False))[0]
        assert got is False
        assert not touches(c, np.array([0.5, 0.5]), layer, np.array([0.52, 0.5]), hand_layer,
                           closed)


def test_norm3_is_hypot_within_an_ulp():
    """The kernels' distance is sqrt(x^2 + y^2 + z^2), the definition; CPython's hypot
    (correctly rounded in 3.11) is within an ulp of it over the room's scales."""
    rng = np.random.default_rng(5)
    worst = 0.0
    for _ in range(20_000):
        scale = 10.0 ** rng.uniform(-4, 1)
        a, b, c = rng.uniform(-scale, scale, 3) * (rng.random(3) > 0.1)
        ref = math.hypot(a, b, c)
        got = norm3(a, b, c)
        if ref:
            worst = max(worst, abs(got - ref) / math.ulp(ref))
    assert worst <= 1.0


# --- the kernel as plain Python (NUMBA_DISABLE_JIT=1) ------------------------------------------
EXPERT = 25  # in an action plan: the scripted policy's action


@cache
def walk_transitions(n: int = 6000, seed: int = 9):
    """(states [n, 18], actions [n], u [n, 2]) along random walks from `reset`: each walk
    takes the scripted action with a probability drawn per walk (so many walks reach
    the human and take the ball), else an action from its own Dirichlet preferences (so
    some walks push an arm or the body to its limits; a quarter of them mostly drive the
    body forward or backward); one step in eight forces a noise
    replacement; after a terminal transition, three more steps from there."""
    h = sim()
    rng = np.random.default_rng(seed)
    states, actions, us = [], [], []
    while len(states) < n:
        s, p_expert, left = h.reset(rng), rng.uniform(0.3, 0.95), -1
        pref = rng.dirichlet(np.full(h.n_actions, 0.3))
        if rng.random() < 0.25:  # a walk that mostly drives the body: it meets the walls
            pref = 0.5 * pref + 0.5 * np.eye(h.n_actions)[int(rng.integers(1, 3))]
        for _ in range(int(rng.integers(10, 150))):
            a = (h.expert_action(s) if rng.random() < p_expert
                 else int(rng.choice(h.n_actions, p=pref)))
            u = rng.random(2)
            if rng.random() < 0.125:
                u[0] *= h.noise
            states.append(s)
            actions.append(a)
            us.append(u)
            s, _, term = h.step_batch_uniforms(s[None], np.array([a]), u[None])
            s, term = s[0], bool(term[0])
            left = 3 if term and left < 0 else left - 1
            if left == 0:
                break
    return np.stack(states)[:n], np.array(actions[:n], np.int64), np.stack(us)[:n]


def coverage(states, actions, u) -> tuple[dict, int]:
    """How many transitions of each case the kernel decides, and how many are terminal."""
    h = sim()
    nxt, _, term = h.step_batch_uniforms(states, actions, u)
    a = np.where(u[:, 0] < h.noise, np.minimum((u[:, 1] * 25).astype(np.int64), 24), actions)
    held, now = states[:, HOLDER], nxt[:, HOLDER]
    moved = (a == 1) | (a == 2)
    sign = np.where(a == 1, 1, -1)
    d = np.array(ho.DIRS)[states[:, HEADING]] * sign[:, None]
    tx, ty = states[:, BX] + d[:, 0], states[:, BY] + d[:, 1]
    in_room = (tx >= 2) & (tx <= 18) & (ty >= 2) & (ty <= 18)
    stuck = moved & (nxt[:, BX] == states[:, BX]) & (nxt[:, BY] == states[:, BY])
    arm = (a >= 9) & (a <= 20)
    idx = np.array([e[1] if e[0] == "add" else 0 for e in ho.EFFECTS])[a]
    val = states[np.arange(len(a)), idx] + np.array([e[2] if e[0] == "add" else 0
                                                     for e in ho.EFFECTS])[a]
    in_range = (val >= 0) & (val < np.array(DIMS)[idx])
    same = nxt[np.arange(len(a)), idx] == states[np.arange(len(a)), idx]
    near = 0.1 * np.hypot(states[:, BX] - states[:, HX], states[:, BY] - states[:, HY])
    closed_at_ball = (((states[:, R_OPEN] == 0) & (states[:, RH] == states[:, BALL_LEVEL]))
                      | ((states[:, L_OPEN] == 0) & (states[:, LH] == states[:, BALL_LEVEL])))
    counts = {
        "noise replacements": int((u[:, 0] < h.noise).sum()),
        "right hand takes": int(((held == 0) & (now == 1)).sum()),
        "left hand takes": int(((held == 0) & (now == 2)).sum()),
        "steps from terminal": int((held != 0).sum()),
        "closed hand at ball level": int(closed_at_ball.sum()),
        "within 0.6 m of the human": int((near < 0.6).sum()),
        "move rejected at a wall": int((stuck & ~in_room).sum()),
        "move rejected by the human": int((stuck & in_room).sum()),
        "arm rejected at an index bound": int((arm & ~in_range).sum()),
        "arm rejected at the reach limit": int((arm & in_range & same).sum()),
    }
    return counts, int(term.sum())


def test_random_walks_cover_the_cases():
    """The walks hold every case the kernel decides: noise replacements, takes by either
    hand, steps from terminal states, closed hands by the ball, states by the human,
    moves rejected at a wall, by the human, at an index bound and at the reach limit."""
    counts, n_term = coverage(*walk_transitions())
    assert n_term == counts["right hand takes"] + counts["left hand takes"] + \
        counts["steps from terminal"]
    assert min(counts.values()) >= 10, counts


PLAIN = """
import sys
import numpy as np
from sims.handover import Handover
z = np.load(sys.argv[1])
s = Handover(noise=float(z["noise"]))
nxt, r, t = s.step_batch_uniforms(z["states"], z["actions"], z["u"])
np.savez(sys.argv[2], states=nxt, rewards=r, terminals=t, keys=s.keys(nxt),
         components=np.array([list(s.reward_components(x).values()) for x in nxt[::50]]))
"""


@pytest.mark.parametrize("noise", [0.05])
def test_plain_python_kernel_equals_jitted_on_the_hard_cases(tmp_path, noise):
    """The walks' transitions and the exactly touching states, stepped under
    NUMBA_DISABLE_JIT=1 (plain Python) and jitted: identical, rewards bit for bit."""
    import os
    import subprocess
    import sys

    h = sim(noise)
    ws, wa, wu = walk_transitions()
    ts = touching_states()
    states = np.concatenate([ws, ts])
    actions = np.concatenate([wa, np.zeros(len(ts), np.int64)])
    u = np.concatenate([wu, np.full((len(ts), 2), 0.5)])
    np.savez(tmp_path / "in.npz", states=states, actions=actions, u=u, noise=noise)
    env = {**os.environ, "NUMBA_DISABLE_JIT": "1"}
    subprocess.run([sys.executable, "-c", PLAIN, str(tmp_path / "in.npz"),
                    str(tmp_path / "out.npz")], env=env, check=True, timeout=300,
                   cwd=os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    py = np.load(tmp_path / "out.npz")
    nxt, r, t = h.step_batch_uniforms(states, actions, u)
    np.testing.assert_array_equal(py["states"], nxt)
    np.testing.assert_array_equal(py["terminals"], t)
    assert np.array_equal(py["rewards"].view(np.int64), r.view(np.int64))
    np.testing.assert_array_equal(py["keys"], h.keys(nxt))
    mine = np.array([list(h.reward_components(x).values()) for x in nxt[::50]])
    assert np.array_equal(py["components"].view(np.int64), mine.view(np.int64))
    assert t.sum() >= 100 and not t.all()
