"""Navigation (Sec. 4.2): nav's own rules, its collisions, its reward and its pictures.

What every simulator promises (determinism, noise, keys, JIT parity, errors) is in
tests/test_sims_contract.py.
"""

import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sims.errors import SimulatorError
from sims.nav import Nav, action_name, distance_sum, resolve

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
