"""Write an animated GIF of one episode of a refdop task.

Usage:
    python examples/episode_gif.py TASK [--out FILE] [--steps N] [--seed S]
                                        [--policy scripted|random] [--fps F]

    TASK      nav, fetch or handover
    --out     the GIF to write (default: TASK.gif)
    --steps   the longest episode, in steps (default 40); it stops at a terminal state
    --seed    seeds the start state, the policy and the action noise (default 0)
    --policy  'scripted' (default): fetch follows a shortest lattice path
              (`Fetch.expert_action`), handover walks up and takes the ball
              (`Handover.expert_action`), nav moves each robot greedily towards its
              target; 'random': uniformly random actions

Example:
    python examples/episode_gif.py fetch --out /tmp/fetch.gif --steps 60 --seed 3

Each frame is `sim.render_rgb(state)`; the episode runs with the simulator's
default noise (0.05), so a scripted run can show a randomised action now and then.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable

import numpy as np
from PIL import Image

import sims
from sims.base import Simulator


def nav_greedy(sim, state: np.ndarray) -> int:
    """Each robot's move that lowers its Manhattan distance (row first), else noop."""
    moves = []
    for p, g in zip(state[:3], state[3:], strict=True):
        (r, c), (gr, gc) = divmod(int(p), 4), divmod(int(g), 4)
        moves.append(2 if gr > r else 1 if gr < r else 3 if gc > c else 4 if gc < c else 0)
    return moves[0] + 5 * moves[1] + 25 * moves[2]


def policy_for(sim: Simulator, name: str, rng: np.random.Generator
               ) -> Callable[[np.ndarray], int]:
    """The policy `name` ('scripted' or 'random') for `sim`, as state -> action."""
    if name == "random":
        return lambda state: int(rng.integers(sim.n_actions))
    if sim.name == "nav":
        return lambda state: nav_greedy(sim, state)
    return sim.expert_action


def episode_frames(task: str, steps: int, seed: int, policy: str = "scripted"
                   ) -> list[np.ndarray]:
    """The rendered frames of one episode: the start state, then one per step."""
    sim = sims.make(task)
    rng = np.random.default_rng(seed)
    act = policy_for(sim, policy, rng)
    state = sim.reset(rng)
    frames = [sim.render_rgb(state)]
    for _ in range(steps):
        state, _, terminal = sim.step(state, act(state), rng)
        frames.append(sim.render_rgb(state))
        if terminal:
            break
    return frames


def write_gif(frames: list[np.ndarray], path: str, fps: float = 4.0) -> None:
    """Save frames (uint8 [H, W, 3]) as a looping GIF; the last frame is held longer."""
    images = [Image.fromarray(f) for f in frames]
    ms = int(1000 / fps)
    images[0].save(path, save_all=True, append_images=images[1:], loop=0,
                   duration=[ms] * (len(images) - 1) + [4 * ms], optimize=False)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("task", choices=sorted(sims.TASKS))
    parser.add_argument("--out", default=None)
    parser.add_argument("--steps", type=int, default=40)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--policy", choices=("scripted", "random"), default="scripted")
    parser.add_argument("--fps", type=float, default=4.0)
    args = parser.parse_args(argv)
    if args.steps < 0 or args.seed < 0 or args.fps <= 0:
        parser.error("--steps and --seed must be >= 0 and --fps > 0")
    out = args.out or f"{args.task}.gif"
    frames = episode_frames(args.task, args.steps, args.seed, args.policy)
    write_gif(frames, out, args.fps)
    print(f"wrote {out}: {len(frames)} frames of {args.task} ({args.policy} policy)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
