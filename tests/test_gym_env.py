"""SimEnv (the Gymnasium wrapper) on all three tasks, and the episode GIF example."""

from __future__ import annotations

import importlib.util
import pathlib
import warnings

import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from PIL import Image

import sims
from sims.gym_env import SimEnv

TASKS = ("nav", "fetch", "handover")
ROOT = pathlib.Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("task", TASKS)
def test_check_env_passes(task):
    env = SimEnv(sims.make(task), max_steps=20, render_mode="rgb_array")
    assert env.observation_space.dtype == np.uint8
    assert env.observation_space.shape == env.sim.obs_shape
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # every other check_env warning fails the test
        warnings.filterwarnings("ignore", message=".*spec.*")  # unregistered envs have none
        check_env(env, skip_render_check=False)


@pytest.mark.parametrize("task", TASKS)
def test_seeded_episodes_are_identical_and_truncate_at_max_steps(task):
    def episode(seed):
        env = SimEnv(sims.make(task), max_steps=15)
        obs, info = env.reset(seed=seed)
        out = [(obs.tobytes(), info["key"])]
        for t in range(15):
            obs, r, term, trunc, info = env.step(t % env.action_space.n)
            out.append((obs.tobytes(), r, term, trunc, info["key"]))
            if term:
                break
        return out

    a, b = episode(3), episode(3)
    assert a == b
    last = a[-1]
    assert last[2] or (last[3] and len(a) == 16)  # terminated, or truncated after 15 steps
    assert all(not step[3] for step in a[1:-1])


def test_reset_from_a_given_state_and_render():
    sim = sims.make("fetch")
    env = SimEnv(sim, max_steps=5, render_mode="rgb_array")
    start = sim.goal.copy()
    start[0] -= 1
    obs, info = env.reset(seed=0, options={"state": start})
    np.testing.assert_array_equal(info["state"], start)
    np.testing.assert_array_equal(obs, sim.observe_u8(start))
    assert info["key"] == sim.key(start)
    frame = env.render()
    assert frame.dtype == np.uint8 and frame.shape[2] == 3
    with pytest.raises(ValueError):
        env.reset(options={"state": np.zeros(3)})
    with pytest.raises(ValueError):
        env.step(99)


def _example():
    spec = importlib.util.spec_from_file_location("episode_gif", ROOT / "examples/episode_gif.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.mark.parametrize("task", TASKS)
def test_episode_gif_writes_an_animation(task, tmp_path):
    out = tmp_path / f"{task}.gif"
    assert _example().main([task, "--out", str(out), "--steps", "3", "--seed", "1"]) == 0
    with Image.open(out) as im:
        assert 2 <= im.n_frames <= 4
        assert im.size == tuple(sims.make(task).render_rgb(sims.make(task).reset(
            np.random.default_rng(1))).shape[1::-1])


def test_scripted_policies_finish_their_episodes():
    mod = _example()
    for task in ("fetch", "handover"):
        frames = mod.episode_frames(task, steps=150, seed=2)
        assert len(frames) < 151  # stopped at a terminal state


# --- the registered ids ---------------------------------------------------------------------
GYM_IDS = ("refdop/Nav-v0", "refdop/Fetch-v0", "refdop/Handover-v0")


@pytest.mark.parametrize("env_id", GYM_IDS)
def test_registered_ids_make_and_pass_check_env_without_filters(env_id):
    import gymnasium as gym

    env = gym.make(env_id)
    assert env.spec.max_episode_steps == 100 == sims.GYM_IDS[env_id][1]
    assert env.unwrapped.sim.name == sims.GYM_IDS[env_id][0]
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # any warning at all fails
        check_env(env.unwrapped, skip_render_check=True)
    env.close()


@pytest.mark.parametrize("env_id", GYM_IDS)
def test_two_registered_envs_with_one_seed_agree_for_100_steps(env_id):
    import gymnasium as gym

    def trace(seed):
        env = gym.make(env_id)
        obs, info = env.reset(seed=seed)
        actions = np.random.default_rng(11).integers(0, env.action_space.n, 100)
        out = [(obs.tobytes(), info["key"])]
        for a in actions:
            obs, r, term, trunc, info = env.step(int(a))
            out.append((obs.tobytes(), r, term, trunc, info["key"]))
            if term or trunc:  # a new episode continues the same np_random stream
                obs, info = env.reset()
                out.append((obs.tobytes(), info["key"]))
        return out

    a, b = trace(5), trace(5)
    assert len(a) >= 101 and a == b
    assert trace(6) != a  # the seed matters


def test_registered_step_limit_truncates_at_100_and_can_be_overridden():
    import gymnasium as gym

    env = gym.make("refdop/Nav-v0", noise=0.0)
    state = np.array([0, 1, 2, 15, 12, 3])  # noop forever never reaches the targets
    env.reset(seed=0, options={"state": state})
    flags = [env.step(0)[3] for _ in range(100)]
    assert flags == [False] * 99 + [True]
    short = gym.make("refdop/Nav-v0", max_episode_steps=3, noise=0.0)
    short.reset(seed=0, options={"state": state})
    assert [short.step(0)[3] for _ in range(3)] == [False, False, True]


def test_import_sims_registers_without_importing_the_simulators():
    import subprocess
    import sys

    code = ("import sys, sims, gymnasium; print(all(i in gymnasium.registry for i in "
            "sims.GYM_IDS), [m for m in ('sims.nav', 'sims.gym_env', 'numba', 'pymunk', "
            "'PIL') if m in sys.modules])")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout.split()
    assert out == ["True", "[]"]
