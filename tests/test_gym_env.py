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
@pytest.mark.parametrize("obs_dtype", ["uint8", "float32"])
def test_check_env_passes(task, obs_dtype):
    env = SimEnv(sims.make(task), max_steps=20, render_mode="rgb_array", obs_dtype=obs_dtype)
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
