"""Fetching: a 7-link arm fetches a glass upright while avoiding a plant (Sec. 4.3).

## Description
A planar 7-link arm with revolute joints (`sims.fetch_ik`: link lengths `LINKS`,
joint limits `Q_LO`/`Q_HI`) stands on a table. Its chain lies in the vertical x-z
plane (x forward, z up); the base rides on a lateral rail along y (y to the robot's
left), so the whole plane shifts sideways, and the gripper has a wrist yaw psi about
the vertical axis. The end-effector pose is a lattice point

    (x, y, z) = origin + 0.05 m * (ix, iy, iz),  phi = 15 deg * (ip - 4),  psi = 15 deg * (iw - 4)

with x in [0.20, 0.90], y in [-0.30, 0.30], z in [0.05, 0.60], pitch phi and yaw psi in
[-60, 60] deg. The joint angles are the damped-least-squares IK solution of
(x, z, phi) (formula in `sims.fetch_ik`), solved once for every lattice pose when the
simulator is built, so a step is a lattice move plus a table lookup. The scene holds
a glass (the target, grasp point `target`) and a plant (the obstacle, a vertical
cylinder `plant`).

## Action Space
10 discrete actions, the paper's names in the paper's order (the paper lists
yaw-turn-left twice; we read the second as yaw-turn-right):

| a | name             | effect      | a | name              | effect       |
|---|------------------|-------------|---|-------------------|--------------|
| 0 | arm-up           | iz + 1      | 5 | arm-left          | iy + 1 (+y)  |
| 1 | arm-down         | iz - 1      | 6 | pitch-turn-left   | ip + 1 (up)  |
| 2 | arm-forward      | ix + 1      | 7 | pitch-turn-right  | ip - 1       |
| 3 | arm-backward     | ix - 1      | 8 | yaw-turn-left     | iw + 1 (ccw) |
| 4 | arm-right        | iy - 1 (-y) | 9 | yaw-turn-right    | iw - 1       |

There is no roll, as in the paper. A move is rejected (the arm stays put) when it
leaves the lattice, when the IK error of the new pose is above `IK_TOL`, or when a
link of the new configuration meets the plant or goes below the table
(`sims.fetch_ik.collides`). Noise (Sec. 4.1): with probability `noise` (0.05) the
action is replaced by a uniformly random action (which may be the same one).

## Observation Space
uint8 `[3, S, S]` (S = 32 by default), drawn with Pillow: the overlooking camera as
three orthographic views (`sims.fetch_view`), one per channel, on black. Channel 0,
top (x right, +y up): plant disc, glass disc, the arm's plane as a line from the base
to the end-effector, the gripper as a bar through the end-effector along its yaw.
Channel 1, side (x right, z up): table, plant, glass, the 7-link chain, the gripper
bar along its pitch. Channel 2, front (-y right, z up): table, plant, glass, the
arm's plane up to its highest joint, and the end-effector. Every valid pose has its
own picture (checked over the whole lattice). `observe` is observe_u8 / 255.

## State
int64 `[5]`: `(ix, iy, iz, ip, iw)`, the lattice indices of the end-effector pose;
`joint_angles(state)` gives q. `key(s) = (((ix*13 + iy)*12 + iz)*9 + ip)*9 + iw`.

## Features (TD-search's linear Q, `feature_blocks`)
One-hot of each pose component: x (15 values), y (13), z (12), pitch (9), yaw (9): 58
features, 5 active.

## Rewards
With d_t = |p - p_target| and d_o = |p - c_plant| (metres; c_plant is the centre of
the plant's cylinder), r(s, a, s') = sum_k w_k c_k(s') over `reward_components`:

| component  | c_k                       | w_k  |
|------------|---------------------------|------|
| "target"   | 1 / (1 + d_t / 0.1)       | 0.55 |
| "obstacle" | min(1, d_o / 0.4)         | 0.15 |
| "pitch"    | 1 / (1 + abs(phi) / 15deg)| 0.15 |
| "yaw"      | 1 / (1 + abs(psi) / 15deg)| 0.15 |

Every component lies in [0, 1] and the weights sum to 1, so r lies in [0, 1].

## Starting State (Delta)
A pose drawn uniformly among all valid, non-terminal lattice poses.

## Episode End
Termination: the glass is reached upright: d_t <= 0.025 m (half a lattice step)
and abs(phi), abs(psi) <= 7.5 deg (half an angle step), i.e. the end-effector is on the
glass's lattice node with pitch = yaw = 0. No truncation inside the simulator.

## Arguments
`noise` (default 0.05), `target` (grasp point (x, y, z), default (0.70, 0.15, 0.10),
on the lattice), `plant` ((x, y, radius, height), default (0.50, 0.00, 0.08, 0.35)),
`obs_size` (default 32).
"""

from __future__ import annotations

import math
from functools import lru_cache
from typing import NamedTuple

import numpy as np
from numba import njit
from PIL import Image, ImageDraw

from sims import disk_cache, fetch_ik
from sims.base import Simulator, noisy_action, register_kernels
from sims.errors import SimulatorError
from sims.fetch_view import GRIPPER, VIEW, draw_arm, draw_scene, mapper

ACTIONS = ("arm-up", "arm-down", "arm-forward", "arm-backward", "arm-right", "arm-left",
           "pitch-turn-left", "pitch-turn-right", "yaw-turn-left", "yaw-turn-right")
#: state coordinate each action moves, and by how much (state = ix, iy, iz, ip, iw)
AXIS = np.array([2, 2, 0, 0, 1, 1, 3, 3, 4, 4], np.int64)
DELTA = np.array([1, -1, 1, -1, -1, 1, 1, -1, 1, -1], np.int64)
DIMS = np.array([15, 13, 12, 9, 9], np.int64)
ORIGIN = np.array([0.20, -0.30, 0.05])  # (x, y, z) of lattice index 0, metres
STEP = 0.05  # lattice step, metres
ANGLE_STEP = math.radians(15.0)
COMPONENTS = ("target", "obstacle", "pitch", "yaw")
WEIGHTS = np.array([0.55, 0.15, 0.15, 0.15])
SCALES = np.array([0.1, 0.4])  # distance scale of "target", saturation of "obstacle"


@lru_cache(maxsize=4)
def _ik_table() -> tuple[np.ndarray, np.ndarray]:
    """q [NX, NZ, NP, 7] and IK error [NX, NZ, NP] of every (x, z, phi) lattice pose
    (computed once per machine: sims.disk_cache)."""

    def make() -> dict[str, np.ndarray]:
        ix, iz, ip = np.meshgrid(np.arange(DIMS[0]), np.arange(DIMS[2]), np.arange(DIMS[3]),
                                 indexing="ij")
        t = np.stack([ORIGIN[0] + STEP * ix, ORIGIN[2] + STEP * iz,
                      ANGLE_STEP * (ip - DIMS[3] // 2)], axis=-1)
        q, err = fetch_ik.dls_ik(t.reshape(-1, 3))
        return {"q": q.reshape(*t.shape[:3], 7), "err": err.reshape(t.shape[:3])}

    found = disk_cache.cached("fetch-ik", "", ("sims/fetch.py", "sims/fetch_ik.py"),
                              ("q", "err"), make)
    return found["q"], found["err"]


class FetchConsts(NamedTuple):
    """The constants of fetch's kernels (sims.base): the noise, the move table (`AXIS`,
    `DELTA`), the lattice (`DIMS`, `ORIGIN`, `STEP`, `ANGLE_STEP`), the valid poses
    valid bool [NX, NY, NZ, NP], the grasp point `goal` (x, y, z), the plant's centre,
    the reward's scales and weights and the reach tolerance."""

    noise: float
    axis: np.ndarray
    delta: np.ndarray
    dims: np.ndarray
    valid: np.ndarray
    origin: np.ndarray
    step: float
    angle_step: float
    goal: np.ndarray
    centre: np.ndarray
    scales: np.ndarray
    weights: np.ndarray
    reach_tol: float


@njit(cache=True)
def fetch_components(c, s):
    """(c_target, c_obstacle, c_pitch, c_yaw, d_t, |phi|, |psi|) of pose s = (ix, iy, iz,
    ip, iw): the module docstring's reward table, and what the terminal test reads."""
    dt2 = 0.0
    do2 = 0.0
    for i in range(3):
        p = c.origin[i] + c.step * s[i]
        dg, dc = p - c.goal[i], p - c.centre[i]
        dt2 += dg * dg  # not ** 2: NumPy's pow, without the JIT, differs in the last bit
        do2 += dc * dc
    dt = math.sqrt(dt2)
    phi = abs(s[3] - c.dims[3] // 2) * c.angle_step  # |pitch|
    psi = abs(s[4] - c.dims[4] // 2) * c.angle_step  # |yaw|
    return (1.0 / (1.0 + dt / c.scales[0]), min(1.0, math.sqrt(do2) / c.scales[1]),
            1.0 / (1.0 + phi / c.angle_step), 1.0 / (1.0 + psi / c.angle_step), dt, phi, psi)


@njit(cache=True)
def fetch_terminal(consts, state):
    """The glass is reached upright: d_t <= reach_tol and |phi|, |psi| <= half a step."""
    c = consts
    s = state
    _, _, _, _, dt, phi, psi = fetch_components(c, s)
    return dt <= c.reach_tol and phi <= 0.5 * c.angle_step and psi <= 0.5 * c.angle_step


@njit(cache=True)
def fetch_step(consts, state, a, u0, u1, out):
    """One transition (module docstring) of pose state int64 [5] into out int64 [5]: the
    executed action moves one lattice index, rejected (the arm stays) off the lattice or
    onto an invalid pose. Returns (r = sum_k w_k c_k(s'), terminal)."""
    c = consts
    a = noisy_action(a, u0, u1, c.noise, c.axis.shape[0])
    for i in range(5):
        out[i] = state[i]
    j = c.axis[a]
    v = state[j] + c.delta[a]
    if 0 <= v < c.dims[j]:
        out[j] = v
        if not c.valid[out[0], out[1], out[2], out[3]]:
            out[j] = state[j]
    ct, co, cp, cy, _, _, _ = fetch_components(c, out)
    r = c.weights[0] * ct + c.weights[1] * co + c.weights[2] * cp + c.weights[3] * cy
    return r, fetch_terminal(c, out)


@njit(cache=True)
def fetch_key(consts, state):
    """key(s) = (((ix 13 + iy) 12 + iz) 9 + ip) 9 + iw: the mixed-radix number of s."""
    c = consts
    s = state
    k = s[0]
    for i in range(1, 5):
        k = k * c.dims[i] + s[i]
    return k


register_kernels(FetchConsts, fetch_step, fetch_key, fetch_terminal)


class Fetch(Simulator):
    """A 7-link arm fetching a glass past a plant (Sec. 4.3). See the module docstring."""

    name = "fetch"
    action_names = ACTIONS

    def __init__(self, noise: float = 0.05, target=(0.70, 0.15, 0.10),
                 plant=(0.50, 0.00, 0.08, 0.35), obs_size: int = 32):
        if not 0.0 <= noise <= 1.0:
            raise SimulatorError(f"noise must be a number in [0, 1], got {noise!r}")
        if obs_size < 16:
            raise SimulatorError(f"obs_size must be an integer >= 16, got {obs_size!r}")
        self.noise = float(noise)
        self.target = np.array(target, np.float64)
        self.plant = np.array(plant, np.float64)
        self.centre = np.array([plant[0], plant[1], plant[3] / 2])
        self.reach_tol = STEP / 2
        self.state_shape = (5,)
        self.state_dtype = np.dtype(np.int64)
        self.obs_shape = (3, obs_size, obs_size)
        self.q_table, self.ik_err = _ik_table()
        self.joints = fetch_ik.forward_kinematics(self.q_table)  # [NX, NZ, NP, 8, 2]
        ys = ORIGIN[1] + STEP * np.arange(DIMS[1])
        hit = fetch_ik.collides(self.joints[:, None], ys[None, :, None, None], self.plant)
        #: valid [NX, NY, NZ, NP]: reachable within IK_TOL and collision-free (yaw is free)
        self.valid = (self.ik_err <= fetch_ik.IK_TOL)[:, None] & ~hit
        goal = np.rint((self.target - ORIGIN) / STEP).astype(np.int64)
        self.goal = np.array([*goal, DIMS[3] // 2, DIMS[4] // 2], np.int64)
        if (np.any(goal < 0) or np.any(goal >= DIMS[:3])
                or not np.allclose(ORIGIN + STEP * goal, self.target)
                or not self.valid[tuple(self.goal[:4])]):
            raise SimulatorError(f"target must be a valid lattice point, got {target!r}")
        self.target = ORIGIN + STEP * goal  # bit-equal to `position` on the goal node
        self._panels = ((0, 0), (0, obs_size), (0, 2 * obs_size))  # top, side, front
        self._background = Image.new("L", (obs_size, 3 * obs_size), 0)
        draw_scene(ImageDraw.Draw(self._background), obs_size, self._panels, (60, 100, 170),
                   self.plant, self.target)
        self._pixels = self._pixel_tables(obs_size, rounded=True)
        self._consts = FetchConsts(self.noise, AXIS, DELTA, DIMS, self.valid, ORIGIN, STEP,
                                   ANGLE_STEP, self.target, self.centre, SCALES, WEIGHTS,
                                   float(self.reach_tol))

    def jit_kernels(self) -> FetchConsts:
        return self._consts

    @property
    def n_states(self) -> int:
        return int(self.valid.sum()) * int(DIMS[4])

    def feature_blocks(self) -> list[tuple[str, int, int]]:
        return [(n, j, int(d)) for j, (n, d) in enumerate(zip(("x", "y", "z", "pitch", "yaw"),
                                                                DIMS, strict=True))]

    # --- the model ------------------------------------------------------------------------
    def reset(self, rng: np.random.Generator) -> np.ndarray:
        starts = self._start_poses()
        return starts[rng.integers(len(starts))].copy()

    def all_states(self) -> np.ndarray:
        """Every valid lattice pose, the goal included: int64 [n, 5] in lexicographic order
        (n = 150,192 with the default scene)."""
        idx = np.argwhere(self.valid)
        return np.concatenate([np.repeat(idx, DIMS[4], 0),
                               np.tile(np.arange(DIMS[4]), len(idx))[:, None]], 1).astype(np.int64)

    def start_states(self) -> np.ndarray:
        """The support of Delta (`start_poses`)."""
        return self.start_poses()

    def start_poses(self) -> np.ndarray:
        """The support of Delta, int64 [n, 5]: every valid, non-terminal lattice pose
        (`reset` draws one row uniformly)."""
        return self._start_poses().copy()

    def _start_poses(self) -> np.ndarray:
        if not hasattr(self, "_starts"):
            full = self.all_states()  # every yaw is valid with a valid (x, y, z, pitch)
            self._starts = full[~np.all(full == self.goal, axis=1)]
        return self._starts

    def reward_components(self, state) -> dict[str, float]:
        """c_k(s) of the module docstring's reward table (the kernel's `fetch_components`)."""
        c = fetch_components(self._consts, np.asarray(state, np.int64))
        return dict(zip(COMPONENTS, (float(x) for x in c[:4]), strict=True))

    def reward(self, state) -> float:
        """r = sum_k w_k c_k(s), in the kernel's order."""
        c = self.reward_components(state)
        r = 0.0
        for name, w in zip(COMPONENTS, WEIGHTS, strict=True):
            r += w * c[name]
        return r

    # --- the arm --------------------------------------------------------------------------
    def position(self, state) -> np.ndarray:
        """End-effector (x, y, z) in metres."""
        return ORIGIN + STEP * np.asarray(state[:3], np.float64)

    def pitch(self, state) -> float:
        return ANGLE_STEP * (int(state[3]) - int(DIMS[3]) // 2)

    def yaw(self, state) -> float:
        return ANGLE_STEP * (int(state[4]) - int(DIMS[4]) // 2)

    def joint_angles(self, state) -> np.ndarray:
        """q [7] of the pose: the IK table entry of (x, z, phi)."""
        return self.q_table[state[0], state[2], state[3]].copy()

    def is_valid(self, state) -> bool:
        """In the lattice, reachable within IK_TOL and collision-free."""
        s = np.asarray(state)
        return bool(np.all(s >= 0) and np.all(s < DIMS) and self.valid[tuple(s[:4])])

    # --- a scripted policy ------------------------------------------------------------------
    def goal_distance(self) -> np.ndarray:
        """Fewest noise-free steps from every pose to the goal, int64 [NX, NY, NZ, NP, NW]
        (-1 where the goal cannot be reached or the pose is invalid): breadth-first
        search back from the goal. The moves are symmetric (a rejected move stays), so
        distances to the goal equal distances from it."""
        if not hasattr(self, "_goal_distance"):
            ok = np.broadcast_to(self.valid[..., None], tuple(DIMS))
            dist = np.full(tuple(DIMS), -1, np.int64)
            front = np.zeros(tuple(DIMS), bool)
            front[tuple(self.goal)] = True
            dist[front] = 0
            d = 0
            while front.any():
                nxt = np.zeros_like(front)
                for ax in range(5):
                    lo = [slice(None)] * 5
                    hi = [slice(None)] * 5
                    lo[ax], hi[ax] = slice(None, -1), slice(1, None)
                    nxt[tuple(lo)] |= front[tuple(hi)]
                    nxt[tuple(hi)] |= front[tuple(lo)]
                front = nxt & ok & (dist < 0)
                d += 1
                dist[front] = d
            self._goal_distance = dist
        return self._goal_distance

    def expert_action(self, state) -> int:
        """A scripted policy: the first action (in `ACTIONS` order) whose noise-free move
        lowers `goal_distance`, i.e. one step along a shortest path to the glass."""
        dist = self.goal_distance()
        here = dist[tuple(state)]
        for a in range(len(ACTIONS)):
            nxt = np.array(state, np.int64)
            nxt[AXIS[a]] += DELTA[a]
            if (0 <= nxt[AXIS[a]] < DIMS[AXIS[a]] and self.valid[tuple(nxt[:4])]
                    and 0 <= dist[tuple(nxt)] < here):
                return a
        return 0

    # --- pictures -------------------------------------------------------------------------
    def _pixel_tables(self, size: int, rounded: bool) -> tuple[np.ndarray, ...]:
        """What `draw_arm` needs, in panel pixels, over the whole lattice: the side-view
        chain [NX, NZ, NP, 8, 2] (col, row), the arm plane's coordinate [NY] (top-view row
        = front-view col), the gripper's half-bar vector along the yaw [NW, 2] (top view)
        and along the pitch [NP, 2] (side view), the highest joint's row [NX, NZ, NP]."""
        col, col_y, row = mapper(size)
        j = self.joints
        angles, g = ANGLE_STEP * (np.arange(DIMS[4]) - DIMS[4] // 2), GRIPPER * size / VIEW[3]
        bar = np.stack([g * np.cos(angles), -g * np.sin(angles)], -1)
        out = (np.stack([col(j[..., 0]), row(j[..., 1])], -1),
               col_y(ORIGIN[1] + STEP * np.arange(DIMS[1])), bar, bar[:DIMS[3]],
               row(j[..., 1].max(-1)))
        return tuple(np.rint(v).astype(np.int64) for v in out) if rounded else out

    @staticmethod
    def _arm_pixels(state, tables):
        """One pose's entries of `_pixel_tables`, as Python numbers for Pillow."""
        ix, iy, iz, ip, iw = (int(v) for v in state)
        chain, plane, yaw_bar, pitch_bar, top = tables
        return (chain[ix, iz, ip].tolist(), plane[iy].item(), yaw_bar[iw].tolist(),
                pitch_bar[ip].tolist(), top[ix, iz, ip].item())

    def observe_u8(self, state) -> np.ndarray:
        size = self.obs_shape[1]
        pixels = self._arm_pixels(state, self._pixels)
        img = self._background.copy()
        draw_arm(ImageDraw.Draw(img), size, self._panels, pixels, (150, 255, 200), 1)
        return np.asarray(img, np.uint8).reshape(3, size, size)

    def render_rgb(self, state, size: int = 256) -> np.ndarray:
        """Top, side and front views side by side, in colour, with the pose and reward."""
        img = Image.new("RGB", (3 * size, size + 20), (245, 245, 240))
        draw = ImageDraw.Draw(img)
        panels = ((0, 0), (size, 0), (2 * size, 0))
        draw_scene(draw, size, panels, ((120, 90, 60), (60, 150, 60), (90, 160, 230)),
                   self.plant, self.target)
        pixels = self._arm_pixels(state, self._pixel_tables(size, rounded=False))
        draw_arm(draw, size, panels, pixels, ((240, 160, 60), (240, 120, 20),
                                                    (200, 30, 30)), max(2, size // 80))
        for c, r in pixels[0]:
            draw.ellipse((size + c - 3, r - 3, size + c + 3, r + 3), fill=(60, 60, 60))
        for i in (1, 2):
            draw.line((i * size, 0, i * size, size), fill=(120, 120, 120), width=2)
        draw.text((4, size + 4), f"top | side | front   pose {tuple(int(v) for v in state)}  "
                  f"pitch {math.degrees(self.pitch(state)):+.0f}  "
                  f"yaw {math.degrees(self.yaw(state)):+.0f}  r {self.reward(state):.3f}",
                  fill=(0, 0, 0))
        return np.asarray(img, np.uint8)
