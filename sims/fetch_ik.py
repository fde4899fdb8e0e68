"""Kinematics of the fetch arm: a planar 7-link chain, DLS inverse kinematics, obstacle test.

The chain lies in the vertical x-z plane (x forward, z up); its base joint is at the
origin, on the table (z = 0). Joint i turns link i relative to link i-1, so the
absolute angle of link k (from the +x axis, counter-clockwise towards +z) is

    theta_k = q_1 + ... + q_k,        p_k = p_{k-1} + L_k (cos theta_k, sin theta_k)

and the end-effector pitch is the angle of the last link, phi = theta_7 (phi = 0: the
gripper points horizontally forward, which holds a glass upright).

Inverse kinematics is damped least squares on the task vector t = (x, z, phi),
iterated from the home configuration `Q_HOME` (Wampler 1986; Buss 2009, Eq. 11):

    e      = t* - t(q)                        task error
    dq     = J^T (J J^T + lambda^2 I)^-1 e    J = dt/dq, 3 x 7
    q     <- clip(q + dq, Q_LO, Q_HI)         joint limits enforced at every iteration

with lambda = `DAMPING`, for `IK_ITERS` iterations. A pose is reachable when the final
error is within `IK_TOL` (metres for x and z, radians for phi); a pose that needs a
joint beyond its limit never gets there, so it shows up as an IK error too.
Everything here is NumPy, vectorised over the whole pose lattice at once: `Fetch`
solves every lattice pose once, when it is built, and a step is then a lookup.
"""

from __future__ import annotations

import numpy as np

#: Link lengths L_1..L_7 in metres (sum 1.0 m), base link first.
LINKS = np.array([0.20, 0.20, 0.18, 0.16, 0.12, 0.08, 0.06])
#: Joint limits in radians: q_1 is the base joint (angle of link 1 from +x), then the
#: six relative joints, at +-120 degrees like the KUKA iiwa's bending joints.
Q_LO = np.radians([10.0, -120.0, -120.0, -120.0, -120.0, -120.0, -120.0])
Q_HI = np.radians([170.0, 120.0, 120.0, 120.0, 120.0, 120.0, 120.0])
#: Home configuration, the start of every IK solve: a relaxed arch over the table.
Q_HOME = np.radians([80.0, -30.0, -30.0, -30.0, -20.0, -20.0, 50.0])
DAMPING = 0.05
IK_ITERS = 400
IK_TOL = 1e-3
#: Link thickness used by the collision test (a link is a capsule of this radius).
LINK_RADIUS = 0.03


def forward_kinematics(q: np.ndarray) -> np.ndarray:
    """Joint positions of configurations q [..., 7] -> [..., 8, 2] (x, z), base first."""
    theta = np.cumsum(q, axis=-1)
    steps = LINKS * np.stack([np.cos(theta), np.sin(theta)], axis=-1).swapaxes(-1, -2)
    pts = np.cumsum(steps, axis=-1).swapaxes(-1, -2)  # [..., 7, 2]
    zero = np.zeros((*q.shape[:-1], 1, 2))
    return np.concatenate([zero, pts], axis=-2)


def task_vector(q: np.ndarray) -> np.ndarray:
    """t(q) = (x, z, phi) of the end-effector, [..., 7] -> [..., 3]."""
    theta = np.cumsum(q, axis=-1)
    return np.stack([(LINKS * np.cos(theta)).sum(-1), (LINKS * np.sin(theta)).sum(-1),
                     theta[..., -1]], axis=-1)


def jacobian(q: np.ndarray) -> np.ndarray:
    """J = dt/dq [..., 3, 7]: dx/dq_i = -sum_{k>=i} L_k sin theta_k,
    dz/dq_i = sum_{k>=i} L_k cos theta_k, dphi/dq_i = 1."""
    theta = np.cumsum(q, axis=-1)
    sx = np.cumsum((LINKS * np.sin(theta))[..., ::-1], axis=-1)[..., ::-1]
    cz = np.cumsum((LINKS * np.cos(theta))[..., ::-1], axis=-1)[..., ::-1]
    return np.stack([-sx, cz, np.ones_like(q)], axis=-2)


def dls_ik(targets: np.ndarray, q0: np.ndarray = Q_HOME, damping: float = DAMPING,
           iters: int = IK_ITERS) -> tuple[np.ndarray, np.ndarray]:
    """Damped-least-squares IK (module docstring) for targets [N, 3] = (x, z, phi).

    Returns (q [N, 7] within the joint limits, err [N] = max |e| at the end).
    """
    targets = np.asarray(targets, np.float64)
    q = np.broadcast_to(q0, (len(targets), 7)).copy()
    eye = damping ** 2 * np.eye(3)
    for _ in range(iters):
        e = targets - task_vector(q)
        j = jacobian(q)
        y = np.linalg.solve(j @ j.swapaxes(-1, -2) + eye, e[..., None])
        q = np.clip(q + (j.swapaxes(-1, -2) @ y)[..., 0], Q_LO, Q_HI)
    err = np.abs(targets - task_vector(q)).max(-1)
    return q, err


def segment_hits_box(p0: np.ndarray, p1: np.ndarray, lo: np.ndarray, hi: np.ndarray
                     ) -> np.ndarray:
    """Whether 2D segments p0 -> p1 [..., 2] meet axis-aligned boxes [lo, hi] [..., 2]
    (slab test, vectorised; boxes with lo > hi are empty and never hit)."""
    d = p1 - p0
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / d
        t0 = (lo - p0) * inv
        t1 = (hi - p0) * inv
    # a segment parallel to a slab is inside it for all t, or for none
    par = d == 0.0
    inside = (p0 >= lo) & (p0 <= hi)
    tmin = np.where(par, np.where(inside, -np.inf, np.inf), np.minimum(t0, t1))
    tmax = np.where(par, np.where(inside, np.inf, -np.inf), np.maximum(t0, t1))
    enter = np.maximum(np.maximum(tmin[..., 0], tmin[..., 1]), 0.0)
    leave = np.minimum(np.minimum(tmax[..., 0], tmax[..., 1]), 1.0)
    return (enter <= leave) & np.all(lo <= hi, axis=-1)


def collides(joints: np.ndarray, y: np.ndarray, plant: np.ndarray) -> np.ndarray:
    """Whether the chain hits the plant or the table.

    joints [..., 8, 2] (x, z) of a chain in the plane at lateral offset y [...];
    plant = (x, y, radius, height), a vertical cylinder standing on the table.
    In the plane y, the cylinder grown by `LINK_RADIUS` is the box
    |x - x_p| <= w, 0 <= z <= height + LINK_RADIUS, w = sqrt((r + LINK_RADIUS)^2 - (y - y_p)^2)
    (empty when |y - y_p| > r + LINK_RADIUS). The table: any joint below z = 0.
    """
    px, py, pr, ph = plant
    y = np.asarray(y, np.float64)
    w2 = (pr + LINK_RADIUS) ** 2 - (y - py) ** 2
    w = np.sqrt(np.maximum(w2, 0.0))
    w = np.where(w2 > 0.0, w, -1.0)  # -1: an empty box
    lo = np.stack([px - w, np.zeros_like(w)], axis=-1)[..., None, :]
    hi = np.stack([px + w, np.full_like(w, ph + LINK_RADIUS)], axis=-1)[..., None, :]
    hit = segment_hits_box(joints[..., :-1, :], joints[..., 1:, :], lo, hi).any(-1)
    return hit | (joints[..., 1:, 1] < 0.0).any(-1)
