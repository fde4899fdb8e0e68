"""Cooperative navigation: three robots on a 4x4 grid (Sec. 4.2).

## Description
Three robots share a 4x4 grid of 16 squares. Each robot must reach the target
square of its own colour by a shortest collision-free path. Robots move at the
same time; they never share a square and never swap squares.

## Action Space
A joint action picks one move per robot: 5^3 = 125 discrete actions.

| move index m | name  | effect (row 0 is the top row) |
|--------------|-------|-------------------------------|
| 0            | noop  | stay                          |
| 1            | up    | row - 1                       |
| 2            | down  | row + 1                       |
| 3            | right | col + 1                       |
| 4            | left  | col - 1                       |

The joint action index is `a = m0 + 5 * m1 + 25 * m2` (robot 0 is the fastest
digit), so robot j's move is `(a // 5**j) % 5`. `action_names[a]` is e.g.
`"up/noop/left"` for robots 0/1/2.

Collision rules: a move off the grid stays. Then, in rounds, every robot in a
conflict goes back to its square, all at once: robots proposing one square
(two or three of them) all stay, and two robots that would swap both stay. A
robot that stays keeps its square, so a robot proposing that square is in a
conflict in the next round and stays too; rounds repeat until no conflict is
left. No robot index has priority. Staying never creates a conflict that cannot
be resolved, because the current squares are distinct.

Noise (Sec. 4.1): with probability `noise` (0.05) the joint action is replaced
by a uniformly random joint action (which may be the same one).

## Observation Space
`observe_u8(s)` is uint8 `[3, S, S]` (S = 16 by default), a picture from an
overlooking camera, drawn with Pillow one channel at a time: channel j holds robot
j's target as a hollow square border (255) on the target's cell and robot j as a
filled disc (255, inset max(1, S / 32) pixels from its cell's edges) drawn over it,
on 0. Each channel thus shows one robot and its target, and no robot covers
another's target. As RGB, robot j and its target have the pure colour of channel j
(red, green, blue).

## State
int64 `[6]`: `(p0, p1, p2, g0, g1, g2)`, the squares of the robots and of their
targets, square = 4 * row + col. `key(s) = sum_j p_j 16^j + 4096 sum_j g_j 16^j`.
With the simulator's fixed targets, 16 * 15 * 14 = 3,360 states (`all_states`).

## Features (TD-search's linear Q, `feature_blocks`)
One-hot (robot, cell): three blocks of 16, on p0, p1, p2 (48 features, 3 active). The
targets are fixed by the simulator, so they carry no information and get no block.

## Rewards
With `D(s) = sum_j |row(p_j) - row(g_j)| + |col(p_j) - col(g_j)|` the sum of the
robots' shortest-path lengths (Manhattan distance: the grid has no walls) and
`D_MAX = 18` its largest value (three robots, six steps each),

    r(s, a, s') = 1 - D(s') / D_MAX

so r lies in [0, 1], falls by 1/18 with every step of path still to go, and equals
1 exactly when every robot is on its target. (The paper says "normalized between
[0, 1]" and "inversely proportional" to the summed path lengths; PAPER_NOTES.md
explains why we read that as a linear fall rather than 1 / (1 + D).) With
`reward="inverse"` the reward is the literal reading instead,

    r(s, a, s') = 1 / (1 + D(s'))

also in (0, 1] and 1 exactly at the goal. With `reward="sparse"` (not the paper's; an
extra reading, docs/study-sparse-nav.md) the reward is paid at the goal only,

    r(s, a, s') = 1 if D(s') = 0 (every robot on its target), else 0,

so that the reward says nothing on the way: a planner must look ahead as many steps
as the goal is away to tell one action from another.

## Starting State (Delta)
Targets are fixed (`targets`, default squares 15, 12, 3: each robot crosses the
grid). Robot squares are drawn uniformly among all placements on three distinct
squares, except the solved one.

## Episode End
Termination: all three robots are on their targets (r = 1). There is no
truncation inside the simulator; callers cap episode lengths themselves.

## Arguments
`noise` (default 0.05), `targets` (three distinct squares), `obs_size` (a
multiple of 4, at least 16, default 16: the paper gives no size, and 16 pixels train
the Q-network 4x faster than 32 and learn as well, PAPER_NOTES.md; below 16 a cell is
too small for Pillow to draw a disc), `reward` ('linear', the default, 'inverse' or
'sparse').
"""

from __future__ import annotations

from functools import lru_cache
from typing import NamedTuple

import numpy as np
from numba import njit
from PIL import Image, ImageDraw

from sims.base import Simulator, noisy_action, register_kernels
from sims.errors import SimulatorError

N_ROBOTS = 3
SIDE = 4
D_MAX = 18  # largest D(s): three robots, six steps each
REWARDS = ("linear", "inverse", "sparse")  # r = 1 - D / D_MAX, 1 / (1 + D), or [D == 0]
# The reward kernel's mode codes, REWARDS.index(name): the kernel compares literals (a
# cached kernel must not read module globals), so these must not be renumbered.
REWARD_LINEAR, REWARD_INVERSE, REWARD_SPARSE = 0, 1, 2
MOVES = ("noop", "up", "down", "right", "left")
COLOURS = ((220, 50, 47), (38, 160, 60), (38, 110, 220))  # red, green, blue for people


class NavConsts(NamedTuple):
    """The constants of nav's kernels (sims.base): the noise, the number of joint
    actions (125) and the reward reading's code (`reward`: REWARD_LINEAR 1 - D / 18,
    REWARD_INVERSE 1 / (1 + D), REWARD_SPARSE 1 at the goal, else 0)."""

    noise: float
    n_actions: int
    reward: int


# The kernels hard-code the 4x4 grid and the three robots (// 4, % 4, // 5, % 5 by
# literals, one local per robot) rather than reading SIDE: constant divisors compile
# to shifts and multiplies, cached kernels must not read module globals, and a
# scratch array per step would cost an allocation.


@njit(cache=True)
def _moved(cell, m):
    """The square that move m proposes from `cell` (a move off the grid stays)."""
    r, c = cell // 4, cell % 4
    if m == 1 and r > 0:
        r -= 1
    elif m == 2 and r < 3:
        r += 1
    elif m == 3 and c < 3:
        c += 1
    elif m == 4 and c > 0:
        c -= 1
    return r * 4 + c


@njit(cache=True)
def _in_conflict(d, p, dj, pj, dk, pk):
    """Whether a robot at p proposing d conflicts with the other two: it proposes a
    square another proposes, or it would swap squares with one."""
    return d == dj or d == dk or (d == pj and dj == p) or (d == pk and dk == p)


@njit(cache=True)
def resolve(p0, p1, p2, d0, d1, d2):
    """The squares after the collision rules (module docstring): in rounds, every robot
    in a conflict goes back to its square, all at once, until none is left. A robot
    that goes back keeps its square, which may put the next round's conflict on a
    robot moving onto it; each round moves at least one robot back for good, so at
    most three rounds change anything. No robot index has priority."""
    while True:
        c0 = d0 != p0 and _in_conflict(d0, p0, d1, p1, d2, p2)
        c1 = d1 != p1 and _in_conflict(d1, p1, d0, p0, d2, p2)
        c2 = d2 != p2 and _in_conflict(d2, p2, d0, p0, d1, p1)
        if not (c0 or c1 or c2):
            return d0, d1, d2
        if c0:
            d0 = p0
        if c1:
            d1 = p1
        if c2:
            d2 = p2


@njit(cache=True)
def distance(p, g):
    """|row(p) - row(g)| + |col(p) - col(g)|: one robot's shortest path to its target."""
    return abs(p // 4 - g // 4) + abs(p % 4 - g % 4)


@njit(cache=True)
def reward_of_distance(dist, mode):
    """r(s') of the module docstring (Sec. 4.2) from D(s'), by reading `mode`:
    1 - D / 18 (0, REWARD_LINEAR), 1 / (1 + D) (1, REWARD_INVERSE), or 1 if D = 0
    else 0 (2, REWARD_SPARSE)."""
    if mode == 1:
        return 1.0 / (1.0 + dist)
    if mode == 2:
        return 1.0 if dist == 0 else 0.0
    return 1.0 - dist / 18.0  # 18 = D_MAX


@njit(cache=True)
def nav_step(consts, state, a, u0, u1, out):
    """One transition (module docstring) of state int64 [6] into out int64 [6]; robot j
    moves by the j-th base-5 digit of the executed joint action. Returns (r, terminal)."""
    a = noisy_action(a, u0, u1, consts.noise, consts.n_actions)
    p0, p1, p2 = state[0], state[1], state[2]
    d0, d1, d2 = resolve(p0, p1, p2, _moved(p0, a % 5), _moved(p1, a // 5 % 5),
                         _moved(p2, a // 25 % 5))
    out[0], out[1], out[2] = d0, d1, d2
    out[3], out[4], out[5] = state[3], state[4], state[5]
    dist = distance(d0, state[3]) + distance(d1, state[4]) + distance(d2, state[5])
    return reward_of_distance(dist, consts.reward), dist == 0


@njit(cache=True)
def nav_key(consts, state):
    """key(s) = sum_j p_j 16^j + 4096 sum_j g_j 16^j."""
    return (state[0] + 16 * state[1] + 256 * state[2]
            + 4096 * (state[3] + 16 * state[4] + 256 * state[5]))


@njit(cache=True)
def nav_terminal(consts, state):
    """Every robot is on its target."""
    return state[0] == state[3] and state[1] == state[4] and state[2] == state[5]


register_kernels(NavConsts, nav_step, nav_key, nav_terminal)


def action_name(a: int) -> str:
    """Name of joint action a, robot 0 first, e.g. 'up/noop/left'."""
    return "/".join(MOVES[(a // 5 ** j) % 5] for j in range(N_ROBOTS))


def _box(side_px: int, cell: int, inset: int) -> tuple[int, int, int, int]:
    """Pillow's box of grid cell `cell` in cells of side_px pixels, inset on its top-left
    edges by `inset` pixels (and on its bottom-right by none)."""
    r, c = divmod(int(cell), SIDE)
    x0, y0 = c * side_px + inset, r * side_px + inset
    return (x0, y0, x0 + side_px - 1 - inset, y0 + side_px - 1 - inset)


@lru_cache(maxsize=4)
def channel_pictures(size: int) -> np.ndarray:
    """Every picture one channel of a size x size observation can show: uint8 [16 target
    cells, 16 robot cells, S, S], the robot's disc drawn over its target's border. Drawn
    once per size (256 draws) and shared, read-only, by every Nav of that size."""
    out = np.empty((SIDE * SIDE, SIDE * SIDE, size, size), np.uint8)
    cell = size // SIDE
    inset = max(1, cell // 8)
    for g in range(SIDE * SIDE):
        for p in range(SIDE * SIDE):
            img = Image.new("L", (size, size), 0)
            draw = ImageDraw.Draw(img)
            draw.rectangle(_box(cell, g, 0), outline=255)
            draw.ellipse(_box(cell, p, inset), fill=255)
            out[g, p] = np.asarray(img, np.uint8)
    out.flags.writeable = False
    return out


class Nav(Simulator):
    """Three robots, a 4x4 grid, 125 joint actions (Sec. 4.2). See the module docstring."""

    name = "nav"
    # a Numba kernel paints an image in less time than a dict finds a kept one
    cache_images = False

    def __init__(self, noise: float = 0.05, targets: tuple[int, int, int] = (15, 12, 3),
                 obs_size: int = 16, reward: str = "linear"):
        if reward not in REWARDS:
            raise SimulatorError(f"reward must be one of {', '.join(REWARDS)}, got {reward!r}")
        self.reward_mode = reward
        if not 0.0 <= noise <= 1.0:
            raise SimulatorError(f"noise must be a number in [0, 1], got {noise!r}")
        if len(set(targets)) != N_ROBOTS or not all(0 <= g < SIDE * SIDE for g in targets):
            raise SimulatorError(f"targets must be {N_ROBOTS} distinct squares in [0, 15], "
                                 f"got {targets!r}")
        if obs_size < 16 or obs_size % SIDE:  # below 16 pixels Pillow draws no disc
            raise SimulatorError(f"obs_size must be a multiple of 4, at least 16, got "
                                 f"{obs_size!r}")
        self.noise = float(noise)
        self.targets = np.array(targets, np.int64)
        self.action_names = tuple(action_name(a) for a in range(5 ** N_ROBOTS))
        self.state_shape = (2 * N_ROBOTS,)
        self.obs_shape = (3, obs_size, obs_size)
        self._consts = NavConsts(self.noise, len(self.action_names), REWARDS.index(reward))
        self._channels = channel_pictures(obs_size)

    def jit_kernels(self) -> NavConsts:
        return self._consts

    # --- the model ------------------------------------------------------------------------
    def reset(self, rng: np.random.Generator) -> np.ndarray:
        while True:
            p = rng.choice(SIDE * SIDE, size=N_ROBOTS, replace=False).astype(np.int64)
            if not np.array_equal(p, self.targets):
                return np.concatenate([p, self.targets])

    def reward(self, state) -> float:
        """r(s) of the module docstring, for a state reached by a step."""
        return float(reward_of_distance(distance_sum(state), self._consts.reward))

    # --- the state space ------------------------------------------------------------------
    @property
    def n_states(self) -> int:
        return 16 * 15 * 14

    def all_states(self) -> np.ndarray:
        """Every placement of the robots on three distinct squares with this simulator's
        targets, the solved one included: int64 [3360, 6], in lexicographic order of
        (p0, p1, p2)."""
        p = np.array([(a, b, c) for a in range(16) for b in range(16) for c in range(16)
                      if len({a, b, c}) == 3], np.int64)
        return np.concatenate([p, np.broadcast_to(self.targets, p.shape)], axis=1)

    def start_states(self) -> np.ndarray:
        """The support of Delta: `all_states` without the solved placement, int64 [3359, 6]
        (`reset` draws uniformly among them)."""
        s = self.all_states()
        return s[~np.all(s[:, :N_ROBOTS] == self.targets, axis=1)]

    def feature_blocks(self) -> list[tuple[str, int, int]]:
        return [(f"robot {j} cell", j, SIDE * SIDE) for j in range(N_ROBOTS)]

    # --- pictures -------------------------------------------------------------------------
    def observe_u8(self, state) -> np.ndarray:
        """Channel j is drawn on its own: robot j's disc over target j's border, so that no
        robot's disc covers another robot's target. It depends only on (g_j, p_j), so
        it is looked up in `channel_pictures`, drawn once per size."""
        return self.observe_batch_u8(np.asarray(state)[None])[0]

    def observe_batch_u8(self, states) -> np.ndarray:
        s = np.asarray(states, np.int64).reshape(-1, 2 * N_ROBOTS)
        return self._channels[s[:, N_ROBOTS:], s[:, :N_ROBOTS]]

    def render_rgb(self, state, size: int = 256) -> np.ndarray:
        cell = size // SIDE
        img = Image.new("RGB", (size, size), (245, 245, 240))
        draw = ImageDraw.Draw(img)
        for j, g in enumerate(state[N_ROBOTS:]):
            r, c = divmod(int(g), SIDE)
            tint = tuple(int(0.35 * v + 0.65 * 245) for v in COLOURS[j])
            draw.rectangle((c * cell, r * cell, (c + 1) * cell - 1, (r + 1) * cell - 1), fill=tint)
        for i in range(SIDE + 1):
            draw.line((0, i * cell, size, i * cell), fill=(120, 120, 120), width=2)
            draw.line((i * cell, 0, i * cell, size), fill=(120, 120, 120), width=2)
        for j, p in enumerate(state[:N_ROBOTS]):
            r, c = divmod(int(p), SIDE)
            m = cell // 6
            draw.ellipse((c * cell + m, r * cell + m, (c + 1) * cell - m, (r + 1) * cell - m),
                         fill=COLOURS[j], outline=(30, 30, 30), width=2)
            draw.text((c * cell + cell // 2 - 3, r * cell + cell // 2 - 5), str(j),
                      fill=(255, 255, 255))
        return np.asarray(img, np.uint8)


def distance_sum(state) -> int:
    """D(s) of the module docstring (plain Python, for tests and readers)."""
    return sum(abs(int(p) // SIDE - int(g) // SIDE) + abs(int(p) % SIDE - int(g) % SIDE)
               for p, g in zip(state[:N_ROBOTS], state[N_ROBOTS:], strict=True))
