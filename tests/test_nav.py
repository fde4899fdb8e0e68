"""Navigation (Sec. 4.2): nav's own rules, its collisions, its rewards and its pictures;
the sparse reward (an extra reading) through the exact solver and the harness too.

What every simulator promises (determinism, noise, keys, JIT parity, errors) is in
tests/test_sims_contract.py.
"""

import dataclasses
import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from refdop import config as cfg
from refdop import exact
from refdop.agent.policy import RandomPolicy
from refdop.agent.reference import OneStepPlanner, OptimalPlanner
from refdop.experiment.evaluate import evaluate
from refdop.experiment.harness import make_sim, run_algorithm
from refdop.seeding import make_streams
from sims.errors import SimulatorError
from sims.nav import (
    REWARD_INVERSE,
    REWARD_LINEAR,
    REWARD_SPARSE,
    REWARDS,
    Nav,
    action_name,
    distance_sum,
    nav_step,
    resolve,
    reward_of_distance,
)

SIM = Nav()
QUIET = Nav(noise=0.0)


def valid(s):
    p = s[:3]
    return bool(np.all((0 <= s) & (s < 16))) and len(set(p.tolist())) == 3


def moved(cell, m):
    """Move m's proposal from `cell` (row 0 on top), staying on the grid."""
    r, c = divmod(int(cell), 4)
    dr, dc = ((0, 0), (-1, 0), (1, 0), (0, 1), (0, -1))[m]
    return (r + dr) * 4 + (c + dc) if 0 <= r + dr < 4 and 0 <= c + dc < 4 else int(cell)


def naive_resolve(p, d):
    """The docstring's rule, written as sets: in rounds, every robot that proposes a
    square another proposes, or that would swap with another, goes back; no order."""
    d = list(d)
    while True:
        back = {i for i in range(3) for j in range(3) if i != j and d[i] != p[i]
                and (d[i] == d[j] or (d[i] == p[j] and d[j] == p[i]))}
        if not back:
            return tuple(d)
        for i in back:
            d[i] = p[i]


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), actions=st.lists(st.integers(0, 124), min_size=1,
                                                        max_size=40))
def test_random_action_sequences_keep_nav_invariants(seed, actions):
    rng = np.random.default_rng(seed)
    s = SIM.reset(rng)
    assert valid(s) and not SIM.is_terminal(s)
    for a in actions:
        s2, r, term = SIM.step(s, a, rng)
        assert valid(s2)
        assert r == 1.0 - distance_sum(s2) / 18.0
        assert term == (distance_sum(s2) == 0)
        assert (r == 1.0) == term
        assert np.array_equal(s2[3:], s[3:])  # the targets never move
        # robots move at most one square (Manhattan) per step
        for p, q in zip(s[:3], s2[:3], strict=True):
            assert abs(p // 4 - q // 4) + abs(p % 4 - q % 4) <= 1
        s = s2
        if term:
            break


def test_collision_rules_by_hand():
    rng = np.random.default_rng(0)
    # robots 0 and 1 both move into square 1 (from 0 right, from 2 left): both stay
    s = np.array([0, 2, 15, 15, 12, 3])
    a = 3 + 5 * 4 + 25 * 0
    assert np.array_equal(QUIET.step(s, a, rng)[0][:3], [0, 2, 15])
    # robots 0 and 1 swap (0 right, 1 left): both stay
    s = np.array([0, 1, 15, 15, 12, 3])
    assert np.array_equal(QUIET.step(s, 3 + 5 * 4, rng)[0][:3], [0, 1, 15])
    # robot 0 moves onto robot 1, which stays: robot 0 stays
    assert np.array_equal(QUIET.step(s, 3, rng)[0][:3], [0, 1, 15])
    # a train: robot 1 moves right away, robot 0 follows into its square: allowed
    assert np.array_equal(QUIET.step(s, 3 + 5 * 3, rng)[0][:3], [1, 2, 15])
    # off the grid: stays
    assert np.array_equal(QUIET.step(s, 1 + 5 * 1, rng)[0][:3], [0, 1, 15])
    assert action_name(3 + 5 * 4 + 25 * 1) == "right/left/up"


def test_conflicts_resolve_in_rounds():
    """Round 1 sends robots 1 and 2 back (both propose square 6); robot 0, whose target
    square 5 is robot 1's, is then in a conflict in round 2 and stays too."""
    s = np.array([4, 5, 7, 15, 12, 3])
    a = 3 + 5 * 3 + 25 * 4  # 0 right (4 -> 5), 1 right (5 -> 6), 2 left (7 -> 6)
    assert np.array_equal(QUIET.step(s, a, np.random.default_rng(0))[0][:3], [4, 5, 7])
    assert resolve(4, 5, 7, 5, 6, 6) == (4, 5, 7)
    # three robots turning round a 2x2 block: no shared square, no swap, all move
    assert resolve(0, 1, 5, 1, 5, 4) == (1, 5, 4)


def test_resolve_is_the_naive_rule_on_every_conflict():
    """300 placements of three robots x every joint move: the kernel's rounds equal the
    set-based rule, and robot indices have no priority (permuting the robots permutes
    the outcome)."""
    cells = [c for c in itertools.product(range(16), repeat=3) if len(set(c)) == 3]
    rng = np.random.default_rng(5)
    for p in [cells[i] for i in rng.choice(len(cells), 300, replace=False)]:
        for a in range(125):
            d = tuple(moved(p[j], (a // 5 ** j) % 5) for j in range(3))
            got = resolve(*p, *d)
            assert got == naive_resolve(p, d), (p, d)
            assert len(set(got)) == 3
            for perm in ((1, 0, 2), (2, 1, 0), (1, 2, 0)):
                q = [p[i] for i in perm]
                e = [d[i] for i in perm]
                assert resolve(*q, *e) == tuple(got[i] for i in perm)


def test_reward_formula_on_paper():
    s = np.array([0, 5, 3, 15, 12, 3])  # D = 6 + (2 + 1) + 0 = 9
    assert distance_sum(s) == 9
    assert SIM.reward(s) == 0.5
    far = np.array([15, 0, 3, 0, 15, 12])  # every robot in the opposite corner: D = 18
    assert SIM.reward(far) == 0.0 and distance_sum(far) == 18
    inverse = Nav(reward="inverse")
    assert inverse.reward(s) == 1 / (1 + 9)
    assert inverse.reward(np.array([15, 12, 3, 15, 12, 3])) == 1.0
    s2, r, _ = Nav(noise=0.0, reward="inverse").step(s, 0, np.random.default_rng(0))
    assert r == 1 / (1 + distance_sum(s2))


def test_start_states_are_every_unsolved_placement():
    starts = SIM.start_states()
    assert len(starts) == 16 * 15 * 14 - 1
    assert all(valid(s) for s in starts[::37])
    assert np.all(starts[:, 3:] == SIM.targets)
    assert not np.any(np.all(starts[:, :3] == SIM.targets, axis=1))
    other = Nav(targets=(0, 1, 2))
    assert np.all(other.reset(np.random.default_rng(0))[3:] == [0, 1, 2])


def test_every_state_has_its_own_observation():
    """All 16*15*14 robot placements give pairwise different images, each channel one
    robot's disc over its own target's border."""
    every = SIM.all_states()
    imgs = SIM.observe_batch_u8(every)
    assert len({o.tobytes() for o in imgs}) == len(every) == 3360
    o = SIM.observe_u8(np.array([0, 5, 10, 15, 12, 3]))
    assert o.shape == (3, 16, 16) and set(np.unique(o)) == {0, 255}
    for j, (p, g) in enumerate(((0, 15), (5, 12), (10, 3))):
        assert o[j, (p // 4) * 4 + 2, (p % 4) * 4 + 2] == 255  # the disc's centre
        assert o[j, (g // 4) * 4, (g % 4) * 4] == 255  # the target border's corner
        assert o[j, (g // 4) * 4 + 2, (g % 4) * 4 + 2] == 0  # a hollow border


def test_bad_arguments():
    with pytest.raises(SimulatorError, match="noise"):
        Nav(noise=1.5)
    with pytest.raises(SimulatorError, match="targets"):
        Nav(targets=(1, 1, 2))
    with pytest.raises(SimulatorError, match="obs_size"):
        Nav(obs_size=8)
    with pytest.raises(SimulatorError, match="reward"):
        Nav(reward="square")


@settings(max_examples=60, deadline=None)
@given(st.lists(st.integers(0, 15), min_size=6, max_size=6), st.sampled_from([16, 24, 32]))
def test_looked_up_pictures_equal_pictures_drawn_afresh(state, size):
    """observe_batch_u8 looks channels up in a table drawn at construction; each must
    equal channel j drawn directly: target g_j's border, then robot p_j's disc over it."""
    from PIL import Image, ImageDraw

    sim, cell = Nav(obs_size=size), size // 4
    s = np.array(state, np.int64)
    for j in range(3):
        img = Image.new("L", (size, size), 0)
        draw = ImageDraw.Draw(img)
        (gr, gc), (pr, pc), m = divmod(state[3 + j], 4), divmod(state[j], 4), max(1, cell // 8)
        draw.rectangle((gc * cell, gr * cell, gc * cell + cell - 1, gr * cell + cell - 1),
                       outline=255)
        x0, y0 = pc * cell + m, pr * cell + m  # the disc's box: (x0, y0) + cell - 1 - m
        draw.ellipse((x0, y0, x0 + cell - 1 - m, y0 + cell - 1 - m), fill=255)
        assert np.array_equal(sim.observe_u8(s)[j], np.asarray(img, np.uint8))
    assert np.array_equal(sim.observe_batch_u8(np.stack([s, s[::-1]]))[0], sim.observe_u8(s))


# --- the sparse reward (an extra reading, not the paper's: docs/study-sparse-nav.md) ------
SPARSE = Nav(reward="sparse")


def python(kernel):
    """A jitted kernel's body as Python (under NUMBA_DISABLE_JIT=1 it is that already)."""
    return getattr(kernel, "py_func", kernel)


def test_reward_kernel_of_every_reading_at_every_distance():
    """reward_of_distance for D = 0..18 by each reading's formula, jitted and as Python
    (its py_func) alike: sparse pays 1 at D = 0 and 0 at every other D."""
    want = {REWARD_LINEAR: lambda d: 1.0 - d / 18.0, REWARD_INVERSE: lambda d: 1 / (1 + d),
            REWARD_SPARSE: lambda d: float(d == 0)}
    assert [REWARDS[m] for m in want] == ["linear", "inverse", "sparse"]
    for mode, formula in want.items():
        for d in range(19):
            assert reward_of_distance(d, mode) == python(reward_of_distance)(d, mode)
            assert reward_of_distance(d, mode) == formula(d), (REWARDS[mode], d)


def test_sparse_reward_is_one_exactly_at_the_goal():
    """Nav.reward and a noise-free step from every placement, under three actions: r = 1
    where every robot is on its target (the step's terminal flag), else 0. Action 97
    (down/left/right) reaches the goal from 2^3 placements (each robot on its target,
    where the move runs off the grid, or one square back), noop from the goal only."""
    every = SPARSE.all_states()
    goal = np.all(every[:, :3] == every[:, 3:], axis=1)
    assert goal.sum() == 1
    assert [SPARSE.reward(s) for s in every] == [float(g) for g in goal]
    quiet = Nav(noise=0.0, reward="sparse")
    entered = []
    for a in (0, 2 + 5 * 4 + 25 * 3, 124):
        s2, r, term = quiet.step_batch_uniforms(every, np.full(len(every), a),
                                                np.full((len(every), 2), 0.5))
        d = np.array([distance_sum(s) for s in s2])
        np.testing.assert_array_equal(r, (d == 0).astype(float))
        np.testing.assert_array_equal(term, d == 0)
        entered.append(int(r.sum()))
    assert entered == [1, 8, 0]


def test_sparse_step_kernel_equals_its_python_body():
    """nav_step under the sparse reading's constants, jitted (step_batch_uniforms) and its
    py_func, bit for bit on noisy and noise-free steps from random placements."""
    rng = np.random.default_rng(11)
    every = SPARSE.all_states()
    states = every[rng.integers(0, len(every), 400)]
    actions, u = rng.integers(0, 125, 400), rng.random((400, 2))
    u[::4, 0] *= SPARSE.noise
    nxt, r, term = SPARSE.step_batch_uniforms(states, actions, u)
    consts, out = SPARSE.jit_kernels(), np.empty(6, np.int64)
    assert consts.reward == REWARD_SPARSE
    for k in range(len(states)):
        rk, tk = python(nav_step)(consts, states[k], int(actions[k]), u[k, 0], u[k, 1], out)
        assert (np.array_equal(out, nxt[k]), rk, tk) == (True, r[k], term[k])


def test_exact_solution_under_the_sparse_reward_by_hand():
    """Without noise, from a state whose goal is k steps away along a collision-free path
    (one robot off its target, k = 1 or 2), Q*_gamma's best value is gamma^(k-1) / (1 -
    gamma) (absorbing goal, Eq. 1's target) and the 20-step optimum V_20 = 21 - k (the goal
    pays 1 at each step from the k-th)."""
    quiet = Nav(noise=0.0, reward="sparse")
    g = quiet.targets  # 15, 12, 3
    one, two = np.r_[14, g[1:], g], np.r_[13, g[1:], g]  # robot 0 one, two squares left
    sol = exact.solve(quiet, gamma=0.8, terminal="absorbing", horizon=20)
    best = sol.q_star.rows(np.stack([one, two])).max(axis=1)
    np.testing.assert_allclose(best, [1 / 0.2, 0.8 / 0.2], atol=1e-8)
    v = sol.finite.values[20, sol.finite.table.index(np.stack([one, two]))]
    np.testing.assert_allclose(v, [20.0, 19.0], atol=1e-12)


def test_sparse_one_step_is_at_most_the_optimum():
    """The evaluation's 20 episodes of one seed under the sparse reward: one-step lookahead
    (which sees the goal only from one step away) and a random policy are at most the
    exact optimum, and well below it."""
    ev = make_streams(7).evaluation
    r = {name: evaluate(SPARSE, p, 20, 20, ev, kind)["reward"] for name, (p, kind) in
         dict(optimal=(OptimalPlanner(SPARSE), "planner"),
              one_step=(OneStepPlanner(SPARSE), "planner"),
              random=(RandomPolicy(SPARSE.n_actions), "policy")).items()}
    assert max(r["one_step"], r["random"]) + 5.0 <= r["optimal"] <= 20.0


def test_sparse_reward_through_the_config_and_the_harness():
    """Config.nav_reward offers the simulator's readings; `--set nav_reward=sparse` reaches
    the simulator (config -> make_sim), and one iteration of the harness gives one-step
    <= optimal, the random policy below the optimum."""
    field = {f.name: f for f in dataclasses.fields(cfg.Config)}["nav_reward"]
    assert tuple(field.metadata["choices"]) == REWARDS
    c = cfg.with_overrides(cfg.preset("nav"), ["nav_reward=sparse", "iterations=1"])
    sim = make_sim("nav", c)
    assert sim.reward_mode == "sparse" and sim.jit_kernels().reward == REWARD_SPARSE
    m = {a: run_algorithm(sim, c, 0, a).records[-1].metrics for a in ("one-step", "optimal")}
    assert m["one-step"]["planner_reward"] <= m["optimal"]["planner_reward"]
    assert m["optimal"]["random_policy_reward"] < m["optimal"]["planner_reward"]
    assert m["optimal"]["gap_closed"] == 1.0
