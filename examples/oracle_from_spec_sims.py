"""fetch and handover from docs/spec/fetch.md and docs/spec/handover.md.

Written from the documents alone, like oracle_from_spec.py (whose docstring says how to
run it). Steps, keys and terminals of both, and fetch's pose table (damped-least-squares
IK and the plant's collision box); the images are in oracle_from_spec_views.py.
"""
import math

import numpy as np

# ------------------------------------------------------------------------- fetch

FETCH_DIMS = (15, 13, 12, 9, 9)
FETCH_ORIGIN = (0.20, -0.30, 0.05)
FETCH_STEP = 0.05
ANGLE = math.radians(15.0)  # 0.2617993877991494
# action -> (coordinate, delta): arm-up, arm-down, forward, backward, right, left,
# pitch-turn-left, pitch-turn-right, yaw-turn-left, yaw-turn-right
FETCH_ACTIONS = ((2, 1), (2, -1), (0, 1), (0, -1), (1, -1), (1, 1), (3, 1), (3, -1), (4, 1),
                 (4, -1))


def fetch_key(s):
    ix, iy, iz, ip, iw = (int(v) for v in s)
    return (((ix * 13 + iy) * 12 + iz) * 9 + ip) * 9 + iw


def fetch_reward_terminal(s, target, plant):
    centre = (plant[0], plant[1], plant[3] / 2)
    dt2 = 0.0
    do2 = 0.0
    for i in range(3):
        q = FETCH_ORIGIN[i] + FETCH_STEP * s[i]
        dt2 += (q - target[i]) ** 2
        do2 += (q - centre[i]) ** 2
    d_t = math.sqrt(dt2)
    phi = abs(s[3] - 4) * ANGLE
    psi = abs(s[4] - 4) * ANGLE
    c_t = 1 / (1 + d_t / 0.1)
    c_o = min(1.0, math.sqrt(do2) / 0.4)
    c_p = 1 / (1 + phi / ANGLE)
    c_y = 1 / (1 + psi / ANGLE)
    r = 0.55 * c_t + 0.15 * c_o + 0.15 * c_p + 0.15 * c_y
    terminal = d_t <= 0.025 and phi <= 0.5 * ANGLE and psi <= 0.5 * ANGLE
    return r, terminal


def fetch_step(s, a, u0, u1, noise, valid, target, plant):
    s2 = [int(v) for v in s]
    a = int(a)
    if u0 < noise:
        a = min(int(math.floor(u1 * 10)), 9)
    j, delta = FETCH_ACTIONS[a]
    if 0 <= s2[j] + delta < FETCH_DIMS[j]:
        s2[j] += delta
        if not valid[s2[0], s2[1], s2[2], s2[3]]:
            s2[j] -= delta
    r, t = fetch_reward_terminal(s2, target, plant)
    return tuple(s2), r, t


# fetch's arm: a planar 7-link chain in the x-z plane (sims/fetch_ik.py, as fetch.md states it)
LINKS = np.array([0.20, 0.20, 0.18, 0.16, 0.12, 0.08, 0.06])
Q_LO = np.radians([10.0] + [-120.0] * 6)
Q_HI = np.radians([170.0] + [120.0] * 6)
Q_HOME = np.radians([80.0, -30.0, -30.0, -30.0, -20.0, -20.0, 50.0])


def task_vector(q):
    """t(q) = (sum_k L_k cos theta_k, sum_k L_k sin theta_k, theta_7) for q [..., 7]."""
    th = np.cumsum(q, axis=-1)
    return np.stack([np.sum(LINKS * np.cos(th), -1), np.sum(LINKS * np.sin(th), -1),
                     th[..., -1]], -1)


def dls_ik(t_star, iters=400, damping=0.05):
    """Damped least squares from Q_HOME for targets t_star [..., 3]: the final q and
    max |t* - t(q)| at it. J's rows are (-tail sums of L sin, tail sums of L cos, 1); the
    3 x 3 system (J J^T + damping^2 I) y = e is solved by Cramer's rule (fetch.md: any
    correct solver gives the same table)."""
    q = np.broadcast_to(Q_HOME, t_star.shape[:-1] + (7,)).copy()
    lam2 = damping ** 2
    for _ in range(iters):
        th = np.cumsum(q, axis=-1)
        lc, ls = LINKS * np.cos(th), LINKS * np.sin(th)
        e = (t_star[..., 0] - lc.sum(-1), t_star[..., 1] - ls.sum(-1), t_star[..., 2] - th[..., -1])
        a = -np.cumsum(ls[..., ::-1], -1)[..., ::-1]  # sum over k >= i
        b = np.cumsum(lc[..., ::-1], -1)[..., ::-1]
        m00, m01, m02 = (a * a).sum(-1) + lam2, (a * b).sum(-1), a.sum(-1)
        m11, m12, m22 = (b * b).sum(-1) + lam2, b.sum(-1), 7.0 + lam2
        cof = ((m11 * m22 - m12 * m12, m02 * m12 - m01 * m22, m01 * m12 - m02 * m11),
               (m02 * m12 - m01 * m22, m00 * m22 - m02 * m02, m01 * m02 - m00 * m12),
               (m01 * m12 - m02 * m11, m01 * m02 - m00 * m12, m00 * m11 - m01 * m01))
        det = m00 * cof[0][0] + m01 * cof[0][1] + m02 * cof[0][2]
        y = [(c[0] * e[0] + c[1] * e[1] + c[2] * e[2]) / det for c in cof]  # symmetric M
        q = np.clip(q + a * y[0][..., None] + b * y[1][..., None] + y[2][..., None], Q_LO, Q_HI)
    return q, np.max(np.abs(t_star - task_vector(q)), axis=-1)


def joints(q):
    """J_0 = 0, J_k = J_{k-1} + L_k (cos theta_k, sin theta_k): points [..., 8, 2] (x, z)."""
    th = np.cumsum(q, axis=-1)
    pts = np.zeros(q.shape[:-1] + (8, 2))
    pts[..., 1:, 0] = np.cumsum(LINKS * np.cos(th), -1)
    pts[..., 1:, 1] = np.cumsum(LINKS * np.sin(th), -1)
    return pts


def segments_meet_boxes(P, Q, lo, hi):
    """The slab test of fetch.md, elementwise: segments P -> Q and closed boxes [lo, hi],
    arrays [..., 2] (x, z)."""
    d = Q - P
    with np.errstate(divide="ignore", invalid="ignore"):
        t0, t1 = (lo - P) / d, (hi - P) / d
    inside = (lo <= P) & (P <= hi)
    low = np.where(d == 0, np.where(inside, -np.inf, np.inf), np.minimum(t0, t1))
    high = np.where(d == 0, np.where(inside, np.inf, -np.inf), np.maximum(t0, t1))
    enter = np.maximum(0.0, np.maximum(low[..., 0], low[..., 1]))
    leave = np.minimum(1.0, np.minimum(high[..., 0], high[..., 1]))
    return enter <= leave


def fetch_ik_table():
    """q and err of every (ix, iz, ip): the IK does not depend on iy (the rail)."""
    ix, iz, ip = np.meshgrid(np.arange(15), np.arange(12), np.arange(9), indexing="ij")
    t_star = np.stack([FETCH_ORIGIN[0] + FETCH_STEP * ix, FETCH_ORIGIN[2] + FETCH_STEP * iz,
                       ANGLE * (ip - 4)], -1)
    return dls_ik(t_star)


_IK = None


def ik_table():
    global _IK
    if _IK is None:
        _IK = fetch_ik_table()
    return _IK


def fetch_valid_table(plant):
    """valid [15, 13, 12, 9]: err <= 1e-3, no joint below the table, no segment in the box
    of the plant grown by 0.03 m in the arm's plane y (a box only where w^2 > 0)."""
    px, py, radius, height = plant
    qs, err = ik_table()
    pts = joints(qs)[:, None]  # [15, 1, 12, 9, 8, 2]: every iy shares the chain
    y = FETCH_ORIGIN[1] + FETCH_STEP * np.arange(13)
    w2 = (radius + 0.03) ** 2 - (y - py) ** 2
    w = np.sqrt(np.maximum(w2, 0.0))[None, :, None, None, None]
    lo = np.stack(np.broadcast_arrays(px - w, 0.0), -1)
    hi = np.stack(np.broadcast_arrays(px + w, height + 0.03), -1)
    hit = segments_meet_boxes(pts[..., :-1, :], pts[..., 1:, :], lo, hi).any(-1)
    hit &= (w2 > 0)[None, :, None, None]
    below = (pts[..., 1:, 1] < 0).any(-1)
    return (err <= 1e-3)[:, None] & ~(hit | below)


def solve_fetch_valid(case, x):
    return {"valid": fetch_valid_table(case["params"]["plant"])}


# ---------------------------------------------------------------------- handover

HO_DIMS = (21, 21, 8, 5, 5, 6, 5, 6, 6, 5, 6, 2, 2, 3, 21, 21, 24, 6)
(BX, BY, HEAD, PAN, TILT, RF, RL, RH, LF, LL, LH, ROPEN, LOPEN, HOLDER, HX, HY, CLOCK,
 BALL) = range(18)
SWAY = ((0, 0), (1, 0), (1, 1), (0, 1), (0, 0), (-1, 0), (-1, -1), (0, -1))
DIRS = ((1, 0), (1, 1), (0, 1), (-1, 1), (-1, 0), (-1, -1), (0, -1), (1, -1))
R10, R20, R90 = 10 * (math.pi / 180), 20 * (math.pi / 180), 90 * (math.pi / 180)
CH = [math.cos((h * math.pi) / 4) for h in range(8)]
SH = [math.sin((h * math.pi) / 4) for h in range(8)]
CY = [[math.cos((h * math.pi) / 4 + R20 * (p - 2)) for p in range(5)] for h in range(8)]
SY = [[math.sin((h * math.pi) / 4 + R20 * (p - 2)) for p in range(5)] for h in range(8)]
CT = [math.cos(R10 * t) for t in range(5)]
ST = [math.sin(R10 * t) for t in range(5)]
TAN_HALF = math.tan(R90 / 2)
HAND_INDEX = {0: (RF, RL, RH), 1: (LF, LL, LH)}  # side 0 right, 1 left
# action -> (state index, delta) for the bounded +-1 actions
HO_INDEX_ACTIONS = {5: (TILT, -1), 6: (TILT, 1), 7: (PAN, -1), 8: (PAN, 1),
                    9: (RH, 1), 10: (RH, -1), 11: (RL, 1), 12: (RL, -1), 13: (RF, 1), 14: (RF, -1),
                    15: (LH, 1), 16: (LH, -1), 17: (LL, 1), 18: (LL, -1), 19: (LF, 1), 20: (LF, -1)}
HO_SET_ACTIONS = {21: (ROPEN, 1), 22: (LOPEN, 1), 23: (ROPEN, 0), 24: (LOPEN, 0)}


def handover_key(s):
    k = 0
    for v, d in zip(s, HO_DIMS, strict=True):
        k = k * d + int(v)
    return k


def norm(x, y, z):
    return math.sqrt((x * x + y * y) + z * z)


def reachable(f, l, h):
    return 25 <= (5 + 4 * f) ** 2 + 16 * (l - 2) ** 2 + (5 * h - 20) ** 2 <= 900


def hand_point(s, side):
    f, l, h = (s[i] for i in HAND_INDEX[side])
    sign = -1 if side == 0 else 1
    o0, o1, o2 = 0.10 + 0.04 * f, sign * 0.10 + 0.04 * (l - 2), 0.20 + 0.05 * h
    hd = s[HEAD]
    return ((0.1 * s[BX] + CH[hd] * o0) - SH[hd] * o1, (0.1 * s[BY] + SH[hd] * o0) + CH[hd] * o1,
            o2)


def human_point(s):
    dx, dy = SWAY[s[CLOCK] // 3]
    return 0.1 * (s[HX] + dx), 0.1 * (s[HY] + dy)


def ball_point(s):
    if s[HOLDER] == 1:
        return hand_point(s, 0)
    if s[HOLDER] == 2:
        return hand_point(s, 1)
    hx, hy = human_point(s)
    return hx + (-0.25), hy, 0.20 + 0.05 * s[BALL]


def camera(s):
    cy, sy = CY[s[HEAD]][s[PAN]], SY[s[HEAD]][s[PAN]]
    ct, st = CT[s[TILT]], ST[s[TILT]]
    return ((0.1 * s[BX], 0.1 * s[BY], 0.55), (cy * ct, sy * ct, -st), (sy, -cy, 0.0),
            (cy * st, sy * st, ct))


def project(s, p):
    """(seen, x_n, y_n, d) of point p in the head camera."""
    c, f, r, u = camera(s)
    v = (p[0] - c[0], p[1] - c[1], p[2] - c[2])
    d = (v[0] * f[0] + v[1] * f[1]) + v[2] * f[2]
    if d <= 0.05:
        return False, 0.0, 0.0, d
    k = 1 / (d * TAN_HALF)
    return True, (v[0] * r[0] + v[1] * r[1]) * k, ((v[0] * u[0] + v[1] * u[1]) + v[2] * u[2]) * k, d


def handover_apply(s, a):
    if a in (1, 2):
        v = 1 if a == 1 else -1
        x, y = s[BX] + v * DIRS[s[HEAD]][0], s[BY] + v * DIRS[s[HEAD]][1]
        if 2 <= x <= 18 and 2 <= y <= 18 and (x - s[HX]) ** 2 + (y - s[HY]) ** 2 >= 21:
            s[BX], s[BY] = x, y
    elif a == 3:
        s[HEAD] = (s[HEAD] + 1) % 8
    elif a == 4:
        s[HEAD] = (s[HEAD] - 1) % 8
    elif a in HO_INDEX_ACTIONS:
        i, delta = HO_INDEX_ACTIONS[a]
        if 0 <= s[i] + delta < HO_DIMS[i]:
            s[i] += delta
            for idx in HAND_INDEX.values():
                if i in idx and not reachable(*(s[k] for k in idx)):
                    s[i] -= delta
    elif a in HO_SET_ACTIONS:
        i, v = HO_SET_ACTIONS[a]
        s[i] = v


def handover_reward(s):
    B = ball_point(s)
    L, R = hand_point(s, 1), hand_point(s, 0)
    c_robot = 1 / (1 + norm(B[0] - 0.1 * s[BX], B[1] - 0.1 * s[BY], 0.0) / 0.5)
    c_l = 1 / (1 + norm(L[0] - B[0], L[1] - B[1], L[2] - B[2]) / 0.1)
    c_r = 1 / (1 + norm(R[0] - B[0], R[1] - B[1], R[2] - B[2]) / 0.1)
    seen, xn, yn, _ = project(s, B)
    c_cam = 1 / (1 + norm(xn, yn, 0.0)) if seen else 0.0
    c_lo = 1.0 if s[HOLDER] == 2 else s[LOPEN] * c_l
    c_ro = 1.0 if s[HOLDER] == 1 else s[ROPEN] * c_r
    r = 0.0
    for w, c in ((0.15, c_robot), (0.15, c_l), (0.15, c_r), (0.15, c_cam), (0.2, c_lo),
                 (0.2, c_ro)):
        r += w * c
    return r


def handover_step(s, a, u0, u1, noise):
    s = [int(v) for v in s]
    a = int(a)
    if u0 < noise:
        a = min(int(math.floor(u1 * 25)), 24)
    handover_apply(s, a)
    s[CLOCK] = (s[CLOCK] + 1) % 24
    if s[HOLDER] == 0:
        B = ball_point(s)
        m = 0.04 + 0.03
        for side, open_i, holder in ((0, ROPEN, 1), (1, LOPEN, 2)):
            hand = hand_point(s, side)
            dx, dy = hand[0] - B[0], hand[1] - B[1]
            if s[open_i] == 0 and s[HAND_INDEX[side][2]] == s[BALL] and dx * dx + dy * dy < m * m:
                s[HOLDER] = holder
                break
    return tuple(s), handover_reward(s), s[HOLDER] != 0


# ----------------------------------------------------------------- dispatch

def solve_sim_step(case, x):
    from oracle_from_spec import step_outputs
    p = case["params"]
    if p["task"] == "fetch":
        valid = x["valid"]
        return step_outputs(x, lambda s, a, u: fetch_step(s, a, u[0], u[1], p["noise"], valid,
                                                          p["target"], p["plant"]), fetch_key)
    if p["task"] == "handover":
        return step_outputs(x, lambda s, a, u: handover_step(s, a, u[0], u[1], p["noise"]),
                            handover_key)
    raise NotImplementedError(p["task"])


def solve_sim_observe(case, x):
    p = case["params"]
    if p["task"] == "fetch":
        import oracle_from_spec_views as views
        return {"obs_u8": np.array([views.fetch_image(s, p) for s in x["states"]]),
                "keys": np.array([fetch_key(s) for s in x["states"]], np.int64)}
    if p["task"] == "handover":
        import oracle_from_spec_views as views
        return {"obs_u8": np.array([views.handover_image(s, p) for s in x["states"]]),
                "keys": np.array([handover_key(s) for s in x["states"]], np.int64)}
    raise NotImplementedError(p["task"])
