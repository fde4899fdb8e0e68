"""Oracle cases, stages `sim` and `obs`: simulator steps (uniforms given), observations.

Every step case is a batch: states [K, d], actions [K], u [K, 2] (the noise uniform
and the replacement uniform of `step_batch_uniforms`) -> next states, rewards,
terminal flags and the keys of the next states. Each batch gathers one rule (walls,
collisions, swaps, the ball handover, ...), so a failing case names the rule.
"""

from __future__ import annotations

import numpy as np

import sims
from refdop.oracle.suite import Case, close, exact
from sims import fetch as F
from sims import handover as H
from sims.base import step_batch_kernel

#: reward tolerances: nav and fetch are a few float64 operations (1 - D/18; a weighted
#: sum of sqrt and divisions); handover adds trigonometry and a pinhole projection,
#: where two libms may differ in the last bits and an implementation may reorder.
REWARD_TOL = {"nav": close(1e-12, 1e-12), "fetch": close(1e-12, 1e-12),
              "handover": close(1e-10, 1e-10)}
NO_NOISE = (0.99, 0.0)  # u[k] that never replaces the action (u0 >= noise)


def make_sim(task: str, params: dict):
    """The simulator of a case's params (`task`, `noise`, and `obs_size`, fetch's `target`
    and `plant` where given)."""
    kw = {k: params[k] for k in ("noise", "obs_size") if k in params}
    if task == "fetch":
        kw.update(target=tuple(params["target"]), plant=tuple(params["plant"]))
    return sims.make(task, **kw)


def compute_step(inputs: dict, params: dict) -> dict:
    """kind sim_step: one batch of transitions with the uniforms given."""
    sim = make_sim(params["task"], params)
    if params["task"] == "fetch":  # the pose table is an input too: the kernel reads it
        states = np.ascontiguousarray(inputs["states"], np.int64)
        nxt, r, t = np.empty_like(states), np.empty(len(states)), np.empty(len(states), bool)
        consts = sim.jit_kernels()._replace(valid=np.ascontiguousarray(inputs["valid"], bool))
        step_batch_kernel(consts, states, np.ascontiguousarray(inputs["actions"], np.int64),
                          np.ascontiguousarray(inputs["u"], np.float64), nxt, r, t)
    else:
        nxt, r, t = sim.step_batch_uniforms(inputs["states"], inputs["actions"], inputs["u"])
    return {"next_states": nxt, "rewards": r, "terminals": t, "keys": sim.keys(nxt)}


def compute_observe(inputs: dict, params: dict) -> dict:
    """kind sim_observe: the uint8 images of states, and their keys."""
    sim = make_sim(params["task"], params)
    states = inputs["states"]
    return {"obs_u8": sim.observe_batch_u8(states), "keys": sim.keys(states)}


def compute_fetch_valid(inputs: dict, params: dict) -> dict:
    """kind fetch_valid: the reachable, collision-free pose table [NX, NY, NZ, NP]."""
    return {"valid": make_sim("fetch", params).valid}


KINDS = {"sim_step": compute_step, "sim_observe": compute_observe,
         "fetch_valid": compute_fetch_valid}


def _params(task: str) -> dict:
    p = {"task": task, "noise": 0.05}
    if task == "fetch":
        sim = sims.make("fetch")
        p.update(target=[float(v) for v in sim.target], plant=[float(v) for v in sim.plant])
    return p


def _step(name: str, task: str, doc: str, rows, extra=None) -> Case:
    """A step case from rows (state, action[, (u0, u1)])."""
    states = np.array([r[0] for r in rows], np.int64)
    actions = np.array([r[1] for r in rows], np.int64)
    u = np.array([r[2] if len(r) > 2 else NO_NOISE for r in rows], np.float64)
    inputs = {"states": states, "actions": actions, "u": u, **(extra or {})}
    tol = {"next_states": exact(), "rewards": REWARD_TOL[task], "terminals": exact(),
           "keys": exact()}
    # handover's rewards pass through libm (trigonometry); nav's and fetch's are + - * /
    # and sqrt only, the same bits on every machine
    platform = ("rewards",) if task == "handover" else ()
    return Case(f"sim.{task}.{name}", "sim_step", doc, _params(task), inputs, tolerances=tol,
                platform=platform)


def _observe(task: str, states, doc: str, size: int = 32, suffix: str = "") -> Case:
    p = {**_params(task), "obs_size": size}
    return Case(f"obs.{task}{suffix}", "sim_observe", doc, p,
                {"states": np.array(states, np.int64)},
                tolerances={"obs_u8": exact(), "keys": exact()})


# --- nav --------------------------------------------------------------------------------------
def _a(m0: int, m1: int, m2: int) -> int:
    """Nav's joint action of moves m0, m1, m2 (0 noop, 1 up, 2 down, 3 right, 4 left)."""
    return m0 + 5 * m1 + 25 * m2


def nav_cases(rng: np.random.Generator) -> list[Case]:
    g = [15, 12, 3]  # the default targets; states carry them
    sim = sims.make("nav")
    starts = np.array([sim.reset(rng) for _ in range(48)])
    obs_states = [[0, 5, 10, *g], [14, 12, 3, *g], [15, 12, 3, *g], [1, 2, 3, 0, 6, 7],
                  [12, 3, 15, *g]]  # the last: every robot on another robot's target
    return [
        _step("walls", "nav", "moves off the 4x4 grid stay put", [
            ([0, 5, 10, *g], _a(1, 0, 0)), ([0, 5, 10, *g], _a(4, 0, 0)),
            ([15, 0, 5, *g], _a(2, 1, 4)), ([3, 12, 7, *g], _a(3, 4, 3))]),
        _step("collisions", "nav", "robots proposing one square all stay, all at once (no "
              "index priority): [4, 6, 1] under a = 73 (all propose square 5) stays", [
            ([0, 2, 15, *g], _a(3, 4, 0)), ([4, 6, 1, *g], _a(3, 4, 2)),
            ([0, 1, 15, *g], _a(3, 0, 0))]),
        _step("swaps", "nav", "two robots that would swap squares both stay", [
            ([0, 1, 15, *g], _a(3, 4, 0)), ([15, 5, 9, *g], _a(0, 2, 1))]),
        _step("chain", "nav", "a blocked robot blocks the robots moving onto it, until no "
              "conflict is left; an unblocked chain moves together", [
                  ([1, 2, 3, *g], _a(3, 3, 3)), ([3, 2, 1, *g], _a(4, 4, 4)),
                  ([0, 1, 2, *g], _a(3, 3, 3))]),
        _step("terminal", "nav", "steps onto the targets: r = 1 and terminal", [
            ([14, 12, 3, *g], _a(3, 0, 0)), ([11, 8, 2, *g], _a(2, 2, 3)),
            ([15, 12, 3, *g], _a(0, 0, 0)), ([1, 2, 3, 0, 6, 7], _a(4, 2, 0))]),
        _step("noise", "nav", "u0 < noise replaces the action by min(floor(u1 * 125), 124)", [
            ([0, 5, 10, *g], _a(3, 3, 3), (0.0, 0.0)),
            ([0, 5, 10, *g], _a(3, 3, 3), (0.049999, 0.5)),
            ([0, 5, 10, *g], _a(3, 3, 3), (0.05, 0.5)),
            ([0, 5, 10, *g], _a(3, 3, 3), (0.01, 0.9999999999)),
            ([6, 9, 4, *g], 0, (0.02, 0.123))]),
        _step("random", "nav", "reset states, random actions and uniforms",
              [(s, int(rng.integers(125)), tuple(rng.random(2))) for s in starts]),
        _observe("nav", obs_states, "32x32: channel j alone holds target j's border and "
                 "robot j's disc (the last state: every robot on another robot's target)"),
        _observe("nav", obs_states, "16x16 RGB (nav's default size), as obs.nav", 16, "16"),
    ]


# --- fetch ------------------------------------------------------------------------------------
def _rejected(sim, kind: str):
    """A valid pose and an action whose in-lattice move is refused: 'ik' (unreachable)
    or 'hit' (the arm meets the plant or the table)."""
    from sims.fetch_ik import IK_TOL
    for idx in np.argwhere(sim.valid):
        for a in range(len(F.ACTIONS)):
            j, n = F.AXIS[a], idx.copy()
            if j == 4:
                continue
            n[j] += F.DELTA[a]
            if 0 <= n[j] < F.DIMS[j] and not sim.valid[tuple(n)]:
                unreachable = sim.ik_err[n[0], n[2], n[3]] > IK_TOL
                if unreachable == (kind == "ik"):
                    return [*idx.tolist(), 4], a
    raise AssertionError(f"no {kind} rejection")  # the default scene has both


def _at_edge(sim, axis: int, end: int) -> list[int]:
    """The first valid pose (lexicographic order) whose coordinate `axis` is `end`."""
    poses = sim.all_states()
    return poses[poses[:, axis] == end][0].tolist()


def fetch_cases(rng: np.random.Generator) -> list[Case]:
    sim = sims.make("fetch")
    valid = {"valid": sim.valid.copy()}
    goal = sim.goal.tolist()
    near = [goal[0] - 1, *goal[1:]]
    ik, hit = _rejected(sim, "ik"), _rejected(sim, "hit")
    free = [8, 9, 5, 4, 4]  # a valid pose from which every action moves
    picks = [sim.reset(rng) for _ in range(48)]
    edges = [(_at_edge(sim, j, end), a) for j, end, a in (
        (0, 0, 3), (0, 14, 2), (1, 0, 4), (1, 12, 5), (2, 0, 1), (2, 11, 0), (3, 0, 7),
        (3, 8, 6), (4, 0, 9), (4, 8, 8))]
    return [
        Case("sim.fetch.valid", "fetch_valid", "the pose table: IK error <= IK_TOL and no "
             "collision (an input of every fetch step case)", _params("fetch"), {},
             tolerances={"valid": exact()}),
        _step("lattice", "fetch", "moves off the pose lattice stay put (valid poses at each "
              "end of each axis)", edges, valid),
        _step("rejected", "fetch", "a move into an unreachable pose, or one where the arm "
              "meets the plant or the table, is refused", [ik, hit], valid),
        _step("yaw", "fetch", "yaw turns move iw only", [
            (free, 8), ([*free[:4], 8], 8), (free, 9)], valid),
        _step("terminal", "fetch", "reaching the glass upright ends the episode", [
            (near, 2), (goal, 0), ([*goal[:3], 5, 4], 7), ([*goal[:4], 3], 8)], valid),
        _step("noise", "fetch", "u0 < noise replaces the action by min(floor(u1 * 10), 9)", [
            (free, 0, (0.0, 0.0)), (free, 0, (0.0499, 0.95)), (free, 0, (0.05, 0.95)),
            (free, 0, (0.01, 0.9999999999))], valid),
        _step("random", "fetch", "start states, random actions and uniforms",
              [(s, int(rng.integers(10)), tuple(rng.random(2))) for s in picks], valid),
        _observe("fetch", [goal, near, [0, 0, 0, 0, 0], ik[0]],
                 "top, side and front views, one per channel"),
    ]


# --- handover ---------------------------------------------------------------------------------
def _expert_episode(sim, rng):
    """States and actions of the scripted policy until the ball is taken (noise off)."""
    s, out = sim.reset(rng), []
    for _ in range(300):
        a = sim.expert_action(s)
        out.append((s, a))
        nxt, _, term = sim.step_batch_uniforms(s[None], np.array([a]), np.array([[1.0, 0.0]]))
        s, term = nxt[0], bool(term[0])
        if term:
            return out
    raise AssertionError("the scripted handover did not finish")


def _with(state, **kw):
    s = np.array(state, np.int64)
    for k, v in kw.items():
        s[getattr(H, k.upper())] = v
    return s.tolist()


def _touching(sim, side: int, k: int):
    """The near-touches of hand `side` at heading 0 and sway offset k: rows (d^2 - m^2, bx,
    hx, f, by, hy, l) for the body at (bx, by), the human's base at (hx, hy), the hand at
    lattice (f, l), with the kernel's arithmetic, m = r_ball + r_hand: hand = (cell bx +
    o_f, cell by + o_l) (cos 0 = 1 and sin 0 = 0 add exact zeros), ball = (cell (hx +
    sway_x) - 0.25, cell (hy + sway_y))."""
    c = sim.jit_kernels()
    m = c.ball_radius + c.hand_radius
    cells = np.arange(H.DIMS[H.BX])
    o = np.array(H.OFFSETS[side])[:, :, 0]  # [f, l, (forward, lateral, height)]
    dx = (c.cell * cells[:, None, None] + o[None, None, :, 0, 0]) - (
        c.cell * (cells[None, :, None] + H.SWAY[k][0]) + c.ball_ahead)
    dy = (c.cell * cells[:, None, None] + o[None, None, 0, :, 1]) - (
        c.cell * (cells[None, :, None] + H.SWAY[k][1]))
    ix, iy = np.argwhere(np.abs(dx) < 0.0701), np.argwhere(np.abs(dy) < 0.0701)
    x, y = dx[tuple(ix.T)], dy[tuple(iy.T)]
    d2 = (x[:, None] * x[:, None] + y[None, :] * y[None, :]) - m * m
    a, b = np.nonzero((np.abs(d2) < 1e-12) | (d2 < -1e-4))
    rows = np.concatenate([d2[a, b][:, None], ix[a], iy[b]], 1)
    bx, hx, f, by, hy, lat = rows[:, 1:].astype(int).T
    n = (bx - hx) ** 2 + (by - hy) ** 2  # the body clear of the human: 0.1 sqrt(n) >= 0.45
    lo, hi = H.BODY_CELLS
    ok = (lo <= bx) & (bx <= hi) & (lo <= by) & (by <= hi) & (n >= 21) & np.array(
        H.REACH[side])[f, lat, 3]
    return rows[ok]


def _touch_states(sim) -> dict[str, list]:
    """Heading-0 states whose one closed hand, after a noop (the clock moves on, the human
    sways), touches the ball in real numbers (hand and ball on a 0.01 m grid): d^2 rounds
    to m^2 = (r_ball + r_hand)^2 ('equal': kept, the test is strict), below ('below':
    taken) or above ('above': kept). At heading 0 the kernel's positions are + and *
    of exact tables, so these roundings are everyone's. And 'both': both hands closed on
    the ball (the right one takes it)."""
    out = {"equal": [], "below": [], "above": [], "both": []}
    base = np.array(_with(np.zeros(18, np.int64), pan=2, rl=2, ll=2, r_open=1, l_open=1,
                          ball_level=3), np.int64)
    kinds = (("equal", lambda d: d == 0), ("below", lambda d: (d < 0) & (d > -1e-12)),
             ("above", lambda d: (d > 0) & (d < 1e-12)), ("both", lambda d: d < -1e-4))
    for k in range(8):
        rows = [_touching(sim, side, k) for side in range(2)]
        left = {tuple(r[1:].astype(int)[[0, 1, 3, 4]]): r[1:].astype(int)
                for r in rows[1][rows[1][:, 0] < -1e-4]}
        for side in range(2):
            for kind, hit in kinds:
                for r in rows[side][hit(rows[side][:, 0])]:
                    bx, hx, f, by, hy, lat = r[1:].astype(int).tolist()
                    if len(out[kind]) == 3:
                        break
                    if kind == "both" and (side or (bx, hx, by, hy) not in left):
                        continue
                    s = base.copy()
                    s[[H.BX, H.BY, H.HX, H.HY, H.CLOCK]] = bx, by, hx, hy, (3 * k - 1) % 24
                    s[list(H.HANDS[side])] = f, lat, 3
                    s[H.OPEN[side]] = 0
                    if kind == "both":
                        s[list(H.HANDS[1])] = *left[bx, hx, by, hy][[2, 5]], 3
                        s[H.L_OPEN] = 0
                    post = s.copy()
                    post[H.CLOCK] = 3 * k
                    if sim.is_valid(post):
                        out[kind].append(s.tolist())
    return out


def handover_cases(rng: np.random.Generator) -> list[Case]:
    sim = sims.make("handover")
    ep = _expert_episode(sim, rng)
    take_s, take_a = ep[-1]
    base = sim.reset(rng).tolist()
    wall = _with(base, bx=2, by=10, heading=4)  # facing -x at the room's edge
    human = _with(base, bx=9, by=10, hx=14, hy=10, heading=0)  # 0.5 m from the human
    walk = [s for s, _ in ep[::3]] + [take_s]
    touch = _touch_states(sim)
    held = sim.step_batch_uniforms(np.array([take_s]), np.array([take_a]),
                                   np.array([[1.0, 0.0]]))[0][0].tolist()  # the left hand's
    right = _with(held, holder=1, r_open=0, l_open=1)
    return [
        _step("handover", "handover", "a closed hand touching the ball takes it (terminal); "
              "an open one at the same place does not", [
                  (take_s, take_a), (take_s, 0), (_with(take_s, r_open=1, l_open=1), 0)]),
        _step("touch", "handover", "a noop, then a closed hand in the ball's layer takes it "
              "when dx^2 + dy^2 < (r_ball + r_hand)^2 in float64, strictly: hands touching in "
              "real numbers (heading 0: exact arithmetic) whose d^2 rounds to the bound or "
              "above keep off, below take it; with both hands on the ball the right one "
              "takes it", [(st, 0) for kind in ("equal", "below", "above", "both")
                           for st in touch[kind]]),
        _step("body", "handover", "body moves: blocked by a wall and by the human; turns "
              "wrap the heading", [
                  (wall, 1), (wall, 2), (human, 1), (_with(base, heading=7), 3),
                  (_with(base, heading=0), 4)]),
        _step("arms", "handover", "hand moves: the lattice's ends and the arm's reach", [
            (_with(base, rf=4, rh=0), 13), (_with(base, rh=0), 10), (_with(base, rl=4), 11),
            (_with(base, rh=5), 9), (base, 21), (base, 24), (_with(base, tilt=0), 5),
            (_with(base, pan=4), 8)]),
        _step("held", "handover", "a hand that holds the ball keeps it: opening it, moving "
              "the arm or the body changes nothing of holder (contact runs only while the "
              "human holds the ball); the ball moves with the hand", [
                  (held, 22), (held, 16), (held, 0), (right, 21), (right, 9), (right, 3)]),
        _step("clock", "handover", "the clock wraps 23 -> 0 and the human sways with it", [
            (_with(base, clock=23), 0), (_with(base, clock=2), 0), (_with(base, clock=11), 0)]),
        _step("noise", "handover", "u0 < noise replaces the action by min(floor(u1 * 25), 24)",
              [(base, 1, (0.0, 0.0)), (base, 1, (0.0499, 0.97)), (base, 1, (0.05, 0.97)),
               (base, 1, (0.01, 0.9999999999))]),
        _step("random", "handover", "states of a scripted episode, random actions and uniforms",
              [(s, int(rng.integers(25)), tuple(rng.random(2))) for s in walk]),
        _observe("handover", [base, take_s, _with(take_s, holder=1), wall,
                              _with(take_s, tilt=4), _with(held, tilt=4),
                              _with(take_s, heading=1, pan=1, tilt=3, r_open=0)],
                 "the head camera: human, ball and hands; tilted (a fractional horizon, the "
                 "human cut at the near plane), open and closed hands, a held ball"),
    ]


def build(rng: np.random.Generator) -> list[Case]:
    return nav_cases(rng) + fetch_cases(rng) + handover_cases(rng)
