"""The handover's model (Sec. 4.4) in Numba: its step, key, terminal test and geometry.

This is the one implementation of the task's dynamics and reward: the simulator's
methods, the search and every other caller step through `handover_step` (by way of
sims.base). The state layout, the action table and the formulas are in the module
docstring of sims.handover; `handover_consts()` tables what the kernels read
(`HandoverConsts`). The kernels index the state by number, in the order of
sims.handover's layout: (bx, by, heading, pan, tilt, rf, rl, rh, lf, ll, lh, r_open,
l_open, holder, hx, hy, clock, b) = 0 .. 17.

A step, in order:

1. the executed action: a, or min(floor(u1 * 25), 24) when u0 < noise;
2. its effect (`_apply`): set, wrap, bounded add (undone when the hand leaves its
   arm's reach), or a body move (undone when the body leaves the room or comes within
   0.45 m of the human's base cell);
3. the clock advances; the human stands at base + SWAY[clock // 3];
4. while the human holds the ball: the ball contact (`touches`), right hand first;
5. the reward sum_k w_k c_k(s') on the new state (`components`).

The ball contact. A closed hand in the ball's height layer takes the ball when their
discs overlap, strictly: dx^2 + dy^2 < (r_ball + r_hand)^2, (dx, dy) = hand - ball.
sims.handover_physics states the same rule in pymunk (a query of its collision
engine, whose circle test is this inequality); tests/test_handover.py checks that
the two agree on every decision, exactly touching discs included.

Distances are sqrt(x^2 + y^2 + z^2), one IEEE operation each, in this order, so the
kernels give the same bits jitted and as plain Python (NUMBA_DISABLE_JIT=1). The
cosines and sines are tabled once with Python's math on the same angles.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit

from sims.base import noisy_action, register_kernels
from sims.handover_view import camera_frame, project

#: action effect kinds
NONE, MOVE, WRAP, ADD, SET = 0, 1, 2, 3, 4
KIND_CODES = {"none": NONE, "move": MOVE, "wrap": WRAP, "add": ADD, "set": SET}


class HandoverConsts(NamedTuple):
    """The constants of the handover's kernels (sims.base), tabled by `handover_consts`.

    effect_kind/index/value int64 [25]: per action, the kind (NONE, MOVE, WRAP, ADD, SET),
    the state index it changes and its delta, value or sign; side_of int64 [18]: 0 for
    the right hand's indices, 1 for the left's, -1 otherwise; hand_index int64 [2, 3]:
    the (f, l, h) indices of the right and left hand; reach bool [2, 6, 5, 6] and
    offsets float64 [2, 6, 5, 6, 3]: per hand pose, within the arm's reach, and the
    body-frame (forward, lateral, height); cos_heading/sin_heading [8], cos_yaw/sin_yaw
    [8, 5] (heading + pan), cos_tilt/sin_tilt [5]: the tabled trigonometry."""

    noise: float
    n_actions: int
    effect_kind: np.ndarray
    effect_index: np.ndarray
    effect_value: np.ndarray
    dims: np.ndarray
    side_of: np.ndarray
    hand_index: np.ndarray
    reach: np.ndarray
    offsets: np.ndarray
    dirs: np.ndarray
    sway: np.ndarray
    sway_hold: int
    body_lo: int
    body_hi: int
    cell: float
    min_human_distance: float
    ball_ahead: float
    ball_z0: float
    ball_dz: float
    cos_heading: np.ndarray
    sin_heading: np.ndarray
    cos_yaw: np.ndarray
    sin_yaw: np.ndarray
    cos_tilt: np.ndarray
    sin_tilt: np.ndarray
    head_z: float
    tan_half: float
    near: float
    ball_radius: float
    hand_radius: float
    scales: np.ndarray
    weights: np.ndarray


@njit(cache=True)
def norm3(x, y, z):
    """sqrt(x^2 + y^2 + z^2)."""
    return math.sqrt(x * x + y * y + z * z)


@njit(cache=True)
def body_ok(c, x, y, hx, hy):
    """The body at cell (x, y) is in the room and clear of the human's base (hx, hy)."""
    return (c.body_lo <= x <= c.body_hi and c.body_lo <= y <= c.body_hi
            and c.cell * norm3(float(x - hx), float(y - hy), 0.0) >= c.min_human_distance)


@njit(cache=True)
def in_reach(c, s, side):
    """The hand of `side` (0 right, 1 left) is 0.05 m to 0.30 m from its shoulder."""
    h = c.hand_index
    return c.reach[side, s[h[side, 0]], s[h[side, 1]], s[h[side, 2]]]


@njit(cache=True)
def _apply(c, s, a):
    """Action a's effect on s int64 [18] in place, or none where it is rejected."""
    k, i, v = c.effect_kind[a], c.effect_index[a], c.effect_value[a]
    if k == SET:
        s[i] = v
    elif k == WRAP:
        s[i] = (s[i] + v) % c.dims[i]
    elif k == ADD:  # a bounded add, undone out of the arm's reach
        new = s[i] + v
        if 0 <= new < c.dims[i]:
            old = s[i]
            s[i] = new
            if c.side_of[i] >= 0 and not in_reach(c, s, c.side_of[i]):
                s[i] = old
    elif k == MOVE:  # the body moves one cell along the heading
        x = s[0] + v * c.dirs[s[2], 0]
        y = s[1] + v * c.dirs[s[2], 1]
        if body_ok(c, x, y, s[14], s[15]):
            s[0] = x
            s[1] = y


@njit(cache=True)
def hand(c, s, side):
    """World (x, y, z) of hand `side` (0 right, 1 left): body + R(heading) (f, l), z."""
    x, y = c.cell * s[0], c.cell * s[1]
    co, sn = c.cos_heading[s[2]], c.sin_heading[s[2]]
    h = c.hand_index
    o = c.offsets[side, s[h[side, 0]], s[h[side, 1]], s[h[side, 2]]]
    return x + co * o[0] - sn * o[1], y + sn * o[0] + co * o[1], o[2]


@njit(cache=True)
def human(c, s):
    """The human's (x, y): base cell + SWAY[clock // 3], in metres."""
    k = s[16] // c.sway_hold
    return c.cell * (s[14] + c.sway[k, 0]), c.cell * (s[15] + c.sway[k, 1])


@njit(cache=True)
def ball(c, s):
    """The ball's (x, y, z): at the human's grip while they hold it, else in its hand."""
    if s[13] == 1:
        return hand(c, s, 0)
    if s[13] == 2:
        return hand(c, s, 1)
    hx, hy = human(c, s)
    return hx + c.ball_ahead, hy, c.ball_z0 + c.ball_dz * s[17]


@njit(cache=True)
def camera(c, s):
    """The head camera's frame (sims.handover_view.camera_frame) in state s."""
    return camera_frame(c.cell * s[0], c.cell * s[1], c.cos_yaw[s[2], s[3]],
                        c.sin_yaw[s[2], s[3]], c.cos_tilt[s[4]], c.sin_tilt[s[4]], c.head_z)


@njit(cache=True)
def geometry(c, s):
    """(right hand, left hand, human, ball, camera) of state s: what a picture is drawn
    from, in one call (a reader's call from Python pays the dispatch once)."""
    return hand(c, s, 0), hand(c, s, 1), human(c, s), ball(c, s), camera(c, s)


@njit(cache=True)
def geometry_batch(c, states, hands, who, balls, cams):
    """`geometry` of every row of states int64 [K, 18], into hands float64 [K, 2, 3],
    who [K, 2], balls [K, 3] and cams [K, 4, 3] (centre, forward, right, up)."""
    for k in range(states.shape[0]):
        rh, lh, hu, b, cam = geometry(c, states[k])
        for i in range(3):
            hands[k, 0, i], hands[k, 1, i], balls[k, i] = rh[i], lh[i], b[i]
            for j in range(4):
                cams[k, j, i] = cam[j][i]
        who[k, 0], who[k, 1] = hu[0], hu[1]


@njit(cache=True)
def touches(c, b, layer, p, hand_layer, closed):
    """A closed hand at p in the ball's layer overlaps the ball at b, strictly (module
    docstring)."""
    if not closed or hand_layer != layer:
        return False
    dx = p[0] - b[0]
    dy = p[1] - b[1]
    m = c.ball_radius + c.hand_radius
    return dx * dx + dy * dy < m * m


@njit(cache=True)
def components(c, s):
    """(robot, left_hand, right_hand, camera, left_open, right_open): the reward's c_k(s)
    (sims.handover's module docstring)."""
    b = ball(c, s)
    rh, lh = hand(c, s, 0), hand(c, s, 1)
    near_r = 1.0 / (1.0 + norm3(rh[0] - b[0], rh[1] - b[1], rh[2] - b[2]) / c.scales[1])
    near_l = 1.0 / (1.0 + norm3(lh[0] - b[0], lh[1] - b[1], lh[2] - b[2]) / c.scales[1])
    xn, yn, depth = project(camera(c, s), b, c.tan_half, c.near)
    seen = 1.0 / (1.0 + norm3(xn, yn, 0.0)) if depth > c.near else 0.0
    robot = 1.0 / (1.0 + norm3(b[0] - c.cell * s[0], b[1] - c.cell * s[1], 0.0) / c.scales[0])
    return (robot, near_l, near_r, seen, 1.0 if s[13] == 2 else s[12] * near_l,
            1.0 if s[13] == 1 else s[11] * near_r)


@njit(cache=True)
def handover_step(consts, state, a, u0, u1, out):
    """One transition (module docstring) of state int64 [18] into out int64 [18].
    Returns (r = sum_k w_k c_k(s'), terminal)."""
    c = consts
    a = noisy_action(a, u0, u1, c.noise, c.n_actions)
    for i in range(18):
        out[i] = state[i]
    _apply(c, out, a)
    out[16] = (out[16] + 1) % c.dims[16]  # the clock
    if out[13] == 0:
        b = ball(c, out)
        if touches(c, b, out[17], hand(c, out, 0), out[7], out[11] == 0):
            out[13] = 1
        elif touches(c, b, out[17], hand(c, out, 1), out[10], out[12] == 0):
            out[13] = 2
    k = components(c, out)
    r = 0.0
    for j in range(6):
        r += c.weights[j] * k[j]
    return r, out[13] != 0


@njit(cache=True)
def handover_key(consts, state):
    """The mixed-radix number of the 18 digits of s (radices dims)."""
    c = consts
    s = state
    k = s[0]
    for i in range(1, 18):
        k = k * c.dims[i] + s[i]
    return k


@njit(cache=True)
def handover_terminal(consts, state):
    """A robot hand holds the ball."""
    return state[13] != 0


register_kernels(HandoverConsts, handover_step, handover_key, handover_terminal)


def handover_consts(noise: float, H) -> HandoverConsts:
    """The tables of the kernels, from the module `H` (sims.handover) and the noise."""
    kind, index, value = (np.zeros(len(H.EFFECTS), np.int64) for _ in range(3))
    for a, e in enumerate(H.EFFECTS):
        kind[a] = KIND_CODES[e[0]]
        if e[0] == "move":
            value[a] = e[1]
        elif e[0] != "none":
            index[a], value[a] = e[1], e[2]
    side_of = np.full(len(H.DIMS), -1, np.int64)
    for side, hand_ in enumerate(H.HANDS):
        side_of[list(hand_)] = side
    n_h, n_p, n_t = H.DIMS[H.HEADING], H.DIMS[H.PAN], H.DIMS[H.TILT]
    th = [h * math.pi / 4 for h in range(n_h)]
    yaw = [[th[h] + H.PAN_STEP * (p - 2) for p in range(n_p)] for h in range(n_h)]
    tau = [H.TILT_STEP * t for t in range(n_t)]
    lo, hi = H.BODY_CELLS
    return HandoverConsts(
        float(noise), len(H.ACTIONS), kind, index, value, np.array(H.DIMS, np.int64), side_of,
        np.array(H.HANDS, np.int64), np.array(H.REACH, np.bool_),
        np.array(H.OFFSETS, np.float64), np.array(H.DIRS, np.int64), np.array(H.SWAY, np.int64),
        H.SWAY_HOLD, lo, hi, H.CELL, H.MIN_HUMAN_DISTANCE, H.BALL_AHEAD, H.BALL_Z0,
        H.BALL_DZ, np.array([math.cos(t) for t in th]), np.array([math.sin(t) for t in th]),
        np.array([[math.cos(y) for y in row] for row in yaw]),
        np.array([[math.sin(y) for y in row] for row in yaw]),
        np.array([math.cos(t) for t in tau]), np.array([math.sin(t) for t in tau]),
        H.view.HEAD_Z, H.view.TAN_HALF, H.view.NEAR, H.BALL_RADIUS, H.HAND_RADIUS,
        np.array(H.SCALES, np.float64), np.array(H.WEIGHTS, np.float64))
