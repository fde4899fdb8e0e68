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
`observe(s)` is float32 `[3, S, S]` in [0, 1] (S = 16 by default), an RGB picture
drawn with Pillow from an overlooking camera, channels first: robot j is a filled
disc of the pure colour of channel j (red, green, blue), its target a hollow square
border of the same colour, on black. Each channel thus shows one robot and its
target. `observe_u8` is the same picture as uint8; `observe == observe_u8 / 255`.

## State
int64 `[6]`: `(p0, p1, p2, g0, g1, g2)`, the squares of the robots and of their
targets, square = 4 * row + col. `key(s) = sum_j p_j 16^j + 4096 sum_j g_j 16^j`.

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

also in (0, 1] and 1 exactly at the goal.

## Starting State (Delta)
Targets are fixed (`targets`, default squares 15, 12, 3: each robot crosses the
grid). Robot squares are drawn uniformly among all placements on three distinct
squares, except the solved one.

## Episode End
Termination: all three robots are on their targets (r = 1). There is no
truncation inside the simulator; callers cap episode lengths themselves.

## Arguments
`noise` (default 0.05), `targets` (three distinct squares), `obs_size` (a
multiple of 4, default 16: the paper gives no size, and 16 pixels train the
Q-network 4x faster than 32 and learn as well, PAPER_NOTES.md), `reward`
('linear', the default, or 'inverse').
"""

from __future__ import annotations

import numpy as np
from numba import njit
from PIL import Image, ImageDraw

from refdop.errors import SimulatorError
from sims.base import Simulator, batch_buffers

N_ROBOTS = 3
SIDE = 4
D_MAX = 18  # largest D(s): three robots, six steps each
REWARDS = ("linear", "inverse")  # r = 1 - D / D_MAX, or r = 1 / (1 + D)
MOVES = ("noop", "up", "down", "right", "left")
OBS_COLOURS = ((255, 0, 0), (0, 255, 0), (0, 0, 255))  # robot j: pure channel j
COLOURS = ((220, 50, 47), (38, 160, 60), (38, 110, 220))  # red, green, blue for people


# The kernels hard-code the 4x4 grid (// 4, % 4, // 5, % 5 by literals) rather than
# reading SIDE: constant divisors compile to shifts and multiplies, and cached kernels
# must not read module globals.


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
def _resolve(p, d):
    """Revert proposals d (in place) until no two robots share or swap squares.

    Each round finds every robot in a conflict (it proposes a square another robot
    proposes, or it would swap squares with another robot) and reverts all of them at
    once, so no robot index has priority; a robot that reverts keeps its square, which
    may put a new conflict on a robot moving onto it, so rounds repeat until none is
    left (at most n rounds: every round reverts at least one robot for good).
    """
    n = p.shape[0]
    while True:
        conflict = 0  # bit i: robot i is in a conflict this round
        for i in range(n):
            for j in range(i + 1, n):
                share = d[i] == d[j]
                swap = d[i] == p[j] and d[j] == p[i]
                if share or swap:
                    conflict |= (1 << i) | (1 << j)
        moved_back = False
        for i in range(n):
            if conflict >> i & 1 and d[i] != p[i]:
                d[i] = p[i]
                moved_back = True
        if not moved_back:
            return


@njit(cache=True)
def _distance_sum(s):
    """D(s): sum over robots of the Manhattan distance to the robot's target."""
    n = s.shape[0] // 2
    total = 0
    for j in range(n):
        p, g = s[j], s[n + j]
        total += abs(p // 4 - g // 4) + abs(p % 4 - g % 4)
    return total


@njit(cache=True)
def _step_into(state, a, u0, u1, noise, n_actions, p, d, out):
    """One transition of `state` int64 [6] under joint action a into `out` int64 [6].

    u0, u1 are uniforms (noise draw, random action); p, d int64 [3] are scratch.
    Returns D(s'), the distance sum of the new state.
    """
    n = state.shape[0] // 2
    if u0 < noise:
        a = min(int(u1 * n_actions), n_actions - 1)
    for j in range(n):  # robot j's move is the j-th base-5 digit of a
        p[j] = state[j]
        d[j] = _moved(p[j], a % 5)
        a //= 5
    _resolve(p, d)
    for j in range(n):
        out[j] = d[j]
        out[n + j] = state[n + j]
    return _distance_sum(out)


@njit(cache=True)
def reward_of_distance(dist, inverse):
    """r(s') of the module docstring from D(s'): 1 - D / 18, or 1 / (1 + D) if inverse."""
    return 1.0 / (1.0 + dist) if inverse else 1.0 - dist / 18.0  # 18 = D_MAX


@njit(cache=True)
def _step_batch_kernel(states, actions, u, noise, n_actions,
                       out_states, out_rewards, out_terminal, inverse=False):
    """Step K states at once. states/out_states int64 [K, 6], actions int64 [K],
    u float64 [K, 2] uniforms (noise draw, random action), out_rewards float64 [K],
    out_terminal bool [K]; `inverse` picks the reward reading."""
    n = states.shape[1] // 2
    p = np.empty(n, np.int64)
    d = np.empty(n, np.int64)
    for k in range(states.shape[0]):
        dist = _step_into(states[k], actions[k], u[k, 0], u[k, 1], noise, n_actions, p, d,
                          out_states[k])
        out_rewards[k] = reward_of_distance(dist, inverse)
        out_terminal[k] = dist == 0


@njit(cache=True)
def _keys_kernel(states, out):
    """key(s) = sum_j p_j 16^j + 4096 sum_j g_j 16^j for states int64 [K, 6] -> out [K]."""
    for k in range(states.shape[0]):
        s = states[k]
        out[k] = s[0] + 16 * s[1] + 256 * s[2] + 4096 * (s[3] + 16 * s[4] + 256 * s[5])


def action_name(a: int) -> str:
    """Name of joint action a, robot 0 first, e.g. 'up/noop/left'."""
    return "/".join(MOVES[(a // 5 ** j) % 5] for j in range(N_ROBOTS))


class Nav(Simulator):
    """Three robots, a 4x4 grid, 125 joint actions (Sec. 4.2). See the module docstring."""

    name = "nav"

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
        if obs_size < SIDE or obs_size % SIDE:
            raise SimulatorError(f"obs_size must be a positive multiple of 4, got {obs_size!r}")
        self.noise = float(noise)
        self.targets = np.array(targets, np.int64)
        self.action_names = tuple(action_name(a) for a in range(5 ** N_ROBOTS))
        self.state_shape = (2 * N_ROBOTS,)
        self.state_dtype = np.dtype(np.int64)
        self.obs_shape = (3, obs_size, obs_size)
        self._cell = obs_size // SIDE
        self._background = self._draw_targets()

    # --- the model ------------------------------------------------------------------------
    def reset(self, rng: np.random.Generator) -> np.ndarray:
        while True:
            p = rng.choice(SIDE * SIDE, size=N_ROBOTS, replace=False).astype(np.int64)
            if not np.array_equal(p, self.targets):
                return np.concatenate([p, self.targets])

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

    def step(self, state, action, rng):
        s, r, t = self.step_batch(state[None], np.array([action], np.int64), rng)
        return s[0], float(r[0]), bool(t[0])

    def step_batch(self, states, actions, rng):
        states, actions, u, out_s, out_r, out_t = batch_buffers(states, actions, rng)
        _step_batch_kernel(states, actions, u, self.noise, self.n_actions, out_s, out_r, out_t,
                           self.reward_mode == "inverse")
        return out_s, out_r, out_t

    def step_batch_uniforms(self, states, actions, u):
        """`step_batch` with its random draws as an input: u float64 [K, 2] holds, per row,
        the noise uniform (the action is replaced when u[k, 0] < noise) and the uniform
        that picks the replacement, min(floor(u[k, 1] * 125), 124). step_batch draws u
        as rng.random((K, 2)). Returns (next_states int64 [K, 6], rewards float64 [K],
        terminals bool [K])."""
        states = np.ascontiguousarray(states, np.int64)
        u = np.ascontiguousarray(u, np.float64)
        if u.shape != (len(states), 2):
            raise SimulatorError(f"u must have shape ({len(states)}, 2), got {u.shape}")
        out_s, out_r, out_t = (np.empty_like(states), np.empty(len(states)),
                               np.empty(len(states), np.bool_))
        _step_batch_kernel(states, np.ascontiguousarray(actions, np.int64), u, self.noise,
                           self.n_actions, out_s, out_r, out_t, self.reward_mode == "inverse")
        return out_s, out_r, out_t

    def is_terminal(self, state) -> bool:
        return bool(np.array_equal(state[:N_ROBOTS], state[N_ROBOTS:]))

    def reward(self, state) -> float:
        """r(s) of the module docstring, for a state reached by a step."""
        return float(reward_of_distance(distance_sum(state), self.reward_mode == "inverse"))

    # --- identity -------------------------------------------------------------------------
    def key(self, state) -> int:
        return int(self.keys(np.asarray(state)[None])[0])

    def keys(self, states):
        out = np.empty(len(states), np.int64)
        _keys_kernel(np.ascontiguousarray(states, np.int64), out)
        return out

    # --- pictures -------------------------------------------------------------------------
    def _box(self, cell: int, inset: int) -> tuple[int, int, int, int]:
        r, c = divmod(int(cell), SIDE)
        x0, y0 = c * self._cell + inset, r * self._cell + inset
        return (x0, y0, x0 + self._cell - 1 - inset, y0 + self._cell - 1 - inset)

    def _draw_targets(self, targets=None) -> Image.Image:
        img = Image.new("RGB", self.obs_shape[1:], (0, 0, 0))
        draw = ImageDraw.Draw(img)
        for j, g in enumerate(self.targets if targets is None else targets):
            draw.rectangle(self._box(g, 0), outline=OBS_COLOURS[j])
        return img

    def observe_u8(self, state) -> np.ndarray:
        same = np.array_equal(state[N_ROBOTS:], self.targets)
        img = self._background.copy() if same else self._draw_targets(state[N_ROBOTS:])
        draw = ImageDraw.Draw(img)
        for j in range(N_ROBOTS):
            draw.ellipse(self._box(state[j], max(1, self._cell // 8)), fill=OBS_COLOURS[j])
        return np.ascontiguousarray(np.asarray(img, np.uint8).transpose(2, 0, 1))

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
