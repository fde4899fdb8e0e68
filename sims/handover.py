"""Human-robot handover: a planar humanoid takes a ball from a human (Sec. 4.4).

## Description
A 2 m x 2 m room seen from above (x, y; z up), on a 0.1 m grid. The robot has a
round body (radius 0.15 m) at a grid cell, one of 8 headings (45 deg apart), a head
camera with pan (5 steps of 20 deg, centred) and tilt (0 to 40 deg down, 10 deg
steps), two 2-link arms (upper arm and forearm 0.15 m each, shoulders at body-frame
(0.05, -+0.10, 0.40) m) and two hands that open and close. Each hand sits on a
body-frame lattice: forward 0.10 + 0.04 f (f = 0..5), lateral -+0.10 + 0.04 (l - 2)
(l = 0..4, + is the robot's left), height 0.20 + 0.05 h (h = 0..5); `arm_angles`
gives the arm's shoulder yaw, shoulder pitch and elbow angle (law of cosines).
A human (radius 0.15 m) facing -x holds a ball (radius 0.04 m) 0.25 m in front of
them at height level b (the ball's centre at 0.20 + 0.05 b m). The human sways a
little on a fixed schedule `SWAY`: every 3 steps they move to the next of 8 offsets
of at most one cell from their base cell, so their position is a function of the
state's clock. The ball rides with its holder, and a closed hand touching it (same
height level, discs overlapping) takes it.

A step: (1) the action (or its noisy replacement) moves the robot, if allowed;
(2) the clock advances, so the human may sway; (3) while the human holds the ball,
a closed hand in the ball's height layer whose disc overlaps the ball's takes it
(dx^2 + dy^2 < (r_ball + r_hand)^2, strictly), right hand first; (4) the reward is
computed on the new state. Nothing but the state carries over between steps, so a
search can branch from any state. The step is one jitted kernel
(sims.handover_model); sims.handover_physics states the contact rule in pymunk, the
reference a test holds the kernel to.

## Action Space
25 discrete actions, the paper's names in the paper's order:

| a  | name               | effect       | a  | name               | effect       |
|----|--------------------|--------------|----|--------------------|--------------|
| 0  | body-noop          | -            | 13 | right-arm-forward  | rf + 1       |
| 1  | body-forward       | one cell     | 14 | right-arm-backward | rf - 1       |
| 2  | body-backward      | one cell back| 15 | left-arm-up        | lh + 1       |
| 3  | body-turn-left     | heading + 1  | 16 | left-arm-down      | lh - 1       |
| 4  | body-turn-right    | heading - 1  | 17 | left-arm-left      | ll + 1       |
| 5  | head-up            | tilt - 1     | 18 | left-arm-right     | ll - 1       |
| 6  | head-down          | tilt + 1     | 19 | left-arm-forward   | lf + 1       |
| 7  | head-right         | pan - 1      | 20 | left-arm-backward  | lf - 1       |
| 8  | head-left          | pan + 1      | 21 | open-right-hand    | r_open = 1   |
| 9  | right-arm-up       | rh + 1       | 22 | open-left-hand     | l_open = 1   |
| 10 | right-arm-down     | rh - 1       | 23 | close-right-hand   | r_open = 0   |
| 11 | right-arm-left     | rl + 1       | 24 | close-left-hand    | l_open = 0   |
| 12 | right-arm-right    | rl - 1       |    |                    |              |

Forward/backward move one cell along the heading (diagonal headings move
diagonally); turns are 45 deg (left = counter-clockwise). A move is rejected (the
robot stays put) when it leaves an index range, when the body would leave the room
(centre within 0.2 m of a wall) or come within 0.45 m of the human's base cell (the
human sways at most 0.15 m, so the two never overlap), or when a hand would leave its
arm's reach (0.05 m to 0.30 m from the shoulder). Noise (Sec. 4.1): with probability
`noise` (0.05) the action is replaced by a uniformly random action.

## Observation Space
uint8 `[3, S, S]` RGB (S = 32 by default), drawn with Pillow: the robot's own head
camera, a pinhole 0.55 m above the body centre looking along heading + pan, tilted
down by tilt, with a 90 deg field of view (`sims.handover_view`): wall and floor
(the horizon moves with the tilt), the human (blue), the ball (red), the right hand
(green) and the left hand (yellow), filled when closed, a ring when open.

## State
int64 `[18]`: `(bx, by, heading, pan, tilt, rf, rl, rh, lf, ll, lh, r_open, l_open,
holder, hx, hy, clock, b)`: robot cell, heading, head, right-hand and left-hand
lattice indices, hands open (1) or closed (0), the ball's holder (0 human, 1 right
hand, 2 left hand), the human's base cell, the clock (0..23, one step each step),
the ball's height level. `key` is the mixed-radix number of these digits (`DIMS`).

## Rewards
With b the ball's centre, d_rb the horizontal distance body centre -> ball, d_r and
d_l the distances right/left hand -> ball (metres), (x_n, y_n) the ball's normalised
position in the camera image, r(s, a, s') = sum_k w_k c_k(s') over `reward_components`:

| component    | c_k                                                            | w_k  |
|--------------|----------------------------------------------------------------|------|
| "robot"      | 1 / (1 + d_rb / 0.5)                                           | 0.15 |
| "left_hand"  | 1 / (1 + d_l / 0.1)                                            | 0.15 |
| "right_hand" | 1 / (1 + d_r / 0.1)                                            | 0.15 |
| "camera"     | 1 / (1 + sqrt(x_n^2 + y_n^2)), 0 if behind the camera          | 0.15 |
| "left_open"  | 1 if the left hand holds the ball, else open_l * c_left_hand   | 0.20 |
| "right_open" | 1 if the right hand holds the ball, else open_r * c_right_hand | 0.20 |

(x_n, y_n) is the ball centre's pinhole projection (`sims.handover_view.project`),
scaled so that the image edges are at +-1: the distance from the image centre is
computed in the image frame, independent of the image size.

Every component lies in [0, 1] and the weights sum to 1, so r lies in [0, 1].

## Starting State (Delta)
Robot cell x in 2..8, y in 4..16, any heading; head centred and level; both hands
open at the home pose (f, l, h) = (0, 2, 0); the human's base cell x in 13..16, y in
7..13; the clock in 0..23; the ball's level b in 2..4; all uniform and independent.

## Features (TD-search's linear Q, `feature_blocks`)
One-hot of every one of the 18 state components (173 features, 18 active): the
robot's pose (body cell, heading, head, both hands, hands open) and what its reward
depends on besides (the ball's holder, the human's base cell, the clock, the ball's
level).

## Episode End
Termination: a robot hand holds the ball (holder != 0). No truncation inside the
simulator. The state space (the key's 18 mixed-radix digits) cannot be enumerated.

## Arguments
`noise` (default 0.05), `obs_size` (default 32).
"""

from __future__ import annotations

import math
import sys

import numpy as np
from PIL import Image, ImageDraw

from sims import handover_model as model
from sims import handover_view as view
from sims.base import Simulator
from sims.errors import SimulatorError

ACTIONS = ("body-noop", "body-forward", "body-backward", "body-turn-left", "body-turn-right",
           "head-up", "head-down", "head-right", "head-left",
           "right-arm-up", "right-arm-down", "right-arm-left", "right-arm-right",
           "right-arm-forward", "right-arm-backward",
           "left-arm-up", "left-arm-down", "left-arm-left", "left-arm-right",
           "left-arm-forward", "left-arm-backward",
           "open-right-hand", "open-left-hand", "close-right-hand", "close-left-hand")
(BX, BY, HEADING, PAN, TILT, RF, RL, RH, LF, LL, LH, R_OPEN, L_OPEN, HOLDER, HX, HY, CLOCK,
 BALL_LEVEL) = range(18)
DIMS = (21, 21, 8, 5, 5, 6, 5, 6, 6, 5, 6, 2, 2, 3, 21, 21, 24, 6)
STATE_NAMES = ("bx", "by", "heading", "pan", "tilt", "rf", "rl", "rh", "lf", "ll", "lh",
               "r_open", "l_open", "holder", "hx", "hy", "clock", "b")
CELL, ROOM, ROBOT_RADIUS = 0.1, 2.0, 0.15
BODY_CELLS = (2, 18)  # the body centre stays 0.2 m from the walls
MIN_HUMAN_DISTANCE = 0.45
PAN_STEP, TILT_STEP = math.radians(20.0), math.radians(10.0)
DIRS = ((1, 0), (1, 1), (0, 1), (-1, 1), (-1, 0), (-1, -1), (0, -1), (1, -1))
SWAY = ((0, 0), (1, 0), (1, 1), (0, 1), (0, 0), (-1, 0), (-1, -1), (0, -1))
SWAY_HOLD = 3  # steps per sway offset; the clock's period is 3 * 8 = 24
BALL_AHEAD = -0.25  # the ball's x offset from the human (the human faces -x)
BALL_Z0, BALL_DZ = 0.20, 0.05  # the ball's height at level 0, and per level
BALL_RADIUS, HAND_RADIUS = 0.04, 0.03
UPPER_ARM = FOREARM = 0.15
SIDES = (-1, 1)  # right, left: the sign of the shoulder's lateral offset
HANDS = ((RF, RL, RH), (LF, LL, LH))
OPEN = (R_OPEN, L_OPEN)
COMPONENTS = ("robot", "left_hand", "right_hand", "camera", "left_open", "right_open")
WEIGHTS = (0.15, 0.15, 0.15, 0.15, 0.2, 0.2)
SCALES = (0.5, 0.1)  # distance scales of "robot" and of the hand terms


#: Delta, the start distribution (module docstring): coordinate i uniform in [lo, hi),
#: independently, drawn in this order; the START_FIXED coordinates as given, the rest 0.
START_RANGES = ((BX, 2, 9), (BY, 4, 17), (HEADING, 0, 8), (HX, 13, 17), (HY, 7, 14),
                (CLOCK, 0, 24), (BALL_LEVEL, 2, 5))
START_FIXED = ((PAN, 2), (RL, 2), (LL, 2), (R_OPEN, 1), (L_OPEN, 1))


def hand_offset(side: int, f: int, l: int, h: int) -> tuple[float, float, float]:
    """Body-frame (forward, lateral, height) of a hand's lattice pose; side 0 right, 1 left."""
    return 0.10 + 0.04 * f, SIDES[side] * 0.10 + 0.04 * (l - 2), 0.20 + 0.05 * h


def shoulder(side: int) -> tuple[float, float, float]:
    return 0.05, SIDES[side] * 0.10, 0.40


def _reach_table() -> list:
    """reach[side][f][l][h]: the hand is 0.05 to 0.30 m from its shoulder."""
    def ok(side, f, l, h):
        d = math.dist(hand_offset(side, f, l, h), shoulder(side))
        return 0.05 <= d <= UPPER_ARM + FOREARM
    return [[[[ok(s, f, l, h) for h in range(DIMS[RH])] for l in range(DIMS[RL])]
             for f in range(DIMS[RF])] for s in range(2)]


REACH = _reach_table()
#: OFFSETS[side][f][l][h] = hand_offset(side, f, l, h), tabled for the kernels
OFFSETS = [[[[hand_offset(j, f, l, h) for h in range(DIMS[RH])] for l in range(DIMS[RL])]
            for f in range(DIMS[RF])] for j in range(2)]
#: per action: ("add", index, delta) bounded, ("wrap", index, delta), ("set", index, v),
#: ("move", sign) a body move along the heading, or ("none",)
EFFECTS = (("none",), ("move", 1), ("move", -1), ("wrap", HEADING, 1), ("wrap", HEADING, -1),
           ("add", TILT, -1), ("add", TILT, 1), ("add", PAN, -1), ("add", PAN, 1),
           *[("add", hand[i], d) for hand in HANDS for i, d in ((2, 1), (2, -1), (1, 1),
                                                                 (1, -1), (0, 1), (0, -1))],
           ("set", R_OPEN, 1), ("set", L_OPEN, 1), ("set", R_OPEN, 0), ("set", L_OPEN, 0))
# The kernels read the state by number: the layout above must be 0 .. 17 in this order.
assert (BX, BALL_LEVEL, HOLDER, CLOCK) == (0, 17, 13, 16)


class Handover(Simulator):
    """A planar humanoid takes a ball from a swaying human (Sec. 4.4). See the module
    docstring."""

    name = "handover"
    action_names = ACTIONS

    def __init__(self, noise: float = 0.05, obs_size: int = 32):
        if not 0.0 <= noise <= 1.0:
            raise SimulatorError(f"noise must be a number in [0, 1], got {noise!r}")
        if obs_size < 8:
            raise SimulatorError(f"obs_size must be an integer >= 8, got {obs_size!r}")
        self.noise = float(noise)
        self.state_shape = (len(DIMS),)
        self.obs_shape = (3, obs_size, obs_size)
        self._consts = model.handover_consts(self.noise, sys.modules[__name__])

    def jit_kernels(self) -> model.HandoverConsts:
        return self._consts

    def feature_blocks(self) -> list[tuple[str, int, int]]:
        return [(n, j, d) for j, (n, d) in enumerate(zip(STATE_NAMES, DIMS, strict=True))]

    # --- the model ------------------------------------------------------------------------
    def reset(self, rng: np.random.Generator) -> np.ndarray:
        s = np.zeros(len(DIMS), np.int64)
        for i, v in START_FIXED:
            s[i] = v
        for i, lo, hi in START_RANGES:  # drawn in this order
            s[i] = rng.integers(lo, hi)
        return s

    def is_valid(self, state) -> bool:
        """Indices in range, body in the room and clear of the human, hands in reach."""
        s, c = np.asarray(state, np.int64), self._consts
        return bool(all(0 <= v < d for v, d in zip(s.tolist(), DIMS, strict=True))
                    and model.body_ok(c, s[BX], s[BY], s[HX], s[HY])
                    and model.in_reach(c, s, 0) and model.in_reach(c, s, 1))

    # --- geometry ------------------------------------------------------------------------
    def human_position(self, state, clock: int | None = None) -> tuple[float, float]:
        """The human's (x, y) at `clock` (default: the state's): base cell + SWAY offset."""
        s = np.array(state, np.int64)
        if clock is not None:
            s[CLOCK] = clock
        return model.human(self._consts, s)

    def world(self, state) -> dict:
        """World positions, from the kernels: robot (x, y, heading angle), hands
        [(x, y, z)] x 2 (right, left), human (x, y), ball (x, y, z), the camera frame and
        its tilt."""
        return self.worlds(np.asarray(state, np.int64)[None])[0]

    def worlds(self, states) -> list[dict]:
        """`world` of every row of states [K, 18], from one kernel call."""
        s = np.ascontiguousarray(states, np.int64).reshape(-1, len(DIMS))
        k = len(s)
        hands, who, balls, cams = (np.empty((k, 2, 3)), np.empty((k, 2)), np.empty((k, 3)),
                                   np.empty((k, 4, 3)))
        model.geometry_batch(self._consts, s, hands, who, balls, cams)
        out = []
        for j, row in enumerate(s.tolist()):
            out.append(dict(robot=(CELL * row[BX], CELL * row[BY], row[HEADING] * math.pi / 4),
                            hands=[tuple(h) for h in hands[j].tolist()],
                            human=tuple(who[j].tolist()), ball=tuple(balls[j].tolist()),
                            camera=tuple(tuple(v) for v in cams[j].tolist()),
                            tau=TILT_STEP * row[TILT]))
        return out

    def arm_angles(self, state, side: int) -> tuple[float, float, float]:
        """(shoulder yaw, shoulder pitch, elbow) in radians of arm `side` (0 right, 1 left):
        the 2-link arm pointing at its hand, elbow from the law of cosines
        cos(pi - elbow) = (L1^2 + L2^2 - d^2) / (2 L1 L2); elbow 0 = straight arm. With
        equal links the upper arm rises elbow / 2 above the shoulder-hand line."""
        f, l, h = (int(state[i]) for i in HANDS[side])
        p, q = hand_offset(side, f, l, h), shoulder(side)
        v = [a - b for a, b in zip(p, q, strict=True)]
        d = math.hypot(*v)
        cos_in = (UPPER_ARM ** 2 + FOREARM ** 2 - d ** 2) / (2 * UPPER_ARM * FOREARM)
        elbow = math.pi - math.acos(max(-1.0, min(1.0, cos_in)))
        pitch = math.atan2(v[2], math.hypot(v[0], v[1])) + elbow / 2
        return math.atan2(v[1], v[0]), pitch, elbow

    # --- reward ---------------------------------------------------------------------------
    def reward_components(self, state) -> dict[str, float]:
        """c_k(s) of the module docstring's reward table (the kernel's `components`)."""
        k = model.components(self._consts, np.ascontiguousarray(state, np.int64))
        return dict(zip(COMPONENTS, (float(v) for v in k), strict=True))

    def reward(self, state) -> float:
        """r = sum_k w_k c_k(s), in the kernel's order."""
        k = model.components(self._consts, np.ascontiguousarray(state, np.int64))
        r = 0.0
        for w, v in zip(WEIGHTS, k, strict=True):
            r += w * v
        return r

    # --- a scripted policy ------------------------------------------------------------------
    def expert_action(self, state) -> int:
        """A scripted policy that reads the whole state: walk to the cell 0.5 m in front of
        the human's base cell and face +x; then move the hand on the ball's side to the
        ball's height, lateral offset and distance at the next step (the human sways), and
        close it when it will touch the ball there. Waits (body-noop) out of reach."""
        s = np.asarray(state).tolist()
        if s[HOLDER]:
            return 0
        dx, dy = s[HX] - 5 - s[BX], s[HY] - s[BY]
        want = DIRS.index(((dx > 0) - (dx < 0), (dy > 0) - (dy < 0))) if dx or dy else 0
        if s[HEADING] != want:
            return 3 if (want - s[HEADING]) % 8 <= 4 else 4
        if dx or dy:
            return 1
        hx, hy = self.human_position(s, (s[CLOCK] + 1) % DIMS[CLOCK])
        bx, by = hx + BALL_AHEAD - CELL * s[BX], hy - CELL * s[BY]  # heading 0: body = world
        side = 0 if by < 0 else 1
        fi, li, hi = HANDS[side]
        f, l, z = OFFSETS[side][s[fi]][s[li]][s[hi]]
        if (s[hi] == s[BALL_LEVEL] and s[OPEN[side]]
                and math.hypot(f - bx, l - by) < BALL_RADIUS + HAND_RADIUS):
            return 23 + side  # close-right-hand / close-left-hand
        want_f = min(DIMS[fi] - 1, max(0, round((bx - 0.10) / 0.04)))
        want_l = min(DIMS[li] - 1, max(0, round((by - SIDES[side] * 0.10) / 0.04 + 2)))
        base = 9 + 6 * side  # this arm's up, down, left, right, forward, backward
        for i, want_i, up in ((hi, s[BALL_LEVEL], 0), (li, want_l, 2), (fi, want_f, 4)):
            if s[i] != want_i:
                nxt = list(s)
                nxt[i] += 1 if want_i > s[i] else -1
                if REACH[side][nxt[fi]][nxt[li]][nxt[hi]]:
                    return base + up + (0 if want_i > s[i] else 1)
        return 0

    # --- pictures -------------------------------------------------------------------------
    def _draw_camera(self, s, size: int, w: dict | None = None) -> Image.Image:
        w = self.world(s) if w is None else w
        img = Image.new("RGB", (size, size))
        view.draw_view(ImageDraw.Draw(img), size, w["camera"], w["tau"], w["human"], w["ball"],
                       w["hands"], (s[R_OPEN] == 0, s[L_OPEN] == 0), s[HOLDER], BALL_RADIUS,
                       HAND_RADIUS)
        return img

    def observe_u8(self, state) -> np.ndarray:
        return self.observe_batch_u8(np.asarray(state)[None])[0]

    def observe_batch_u8(self, states) -> np.ndarray:
        """The pictures of states [K, 18], uint8 [K, 3, S, S], their geometry from one
        kernel call."""
        states = np.asarray(states, np.int64)
        out = np.empty((len(states), *self.obs_shape), np.uint8)
        for k, (s, w) in enumerate(zip(states.tolist(), self.worlds(states), strict=True)):
            img = self._draw_camera(s, self.obs_shape[1], w)
            out[k] = np.asarray(img, np.uint8).transpose(2, 0, 1)
        return out

    def render_rgb(self, state, size: int = 256) -> np.ndarray:
        """The top-down map and the robot's camera side by side, with the reward."""
        s = np.asarray(state).tolist()
        w = self.world(state)
        img = Image.new("RGB", (2 * size, size + 20), (245, 245, 240))
        draw = ImageDraw.Draw(img)
        x, y, th = w["robot"]
        view.draw_map(draw, size, ROOM, w["robot"], th + PAN_STEP * (s[PAN] - 2), w["human"],
                      w["ball"], w["hands"], (s[R_OPEN] == 0, s[L_OPEN] == 0), ROBOT_RADIUS)
        img.paste(self._draw_camera(s, size), (size, 0))
        holder = ("human", "right hand", "left hand")[s[HOLDER]]
        draw.text((4, size + 4), f"map | camera   ball: {holder}   clock {s[CLOCK]}   "
                  f"r {self.reward(state):.3f}", fill=(0, 0, 0))
        return np.asarray(img, np.uint8)
