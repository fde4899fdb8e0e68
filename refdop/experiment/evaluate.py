"""The evaluation protocol shared by every algorithm (our reading of Sec. 4).

After each iteration i, the greedy policy pi^i is rolled out from a fixed set of
`eval_episodes` start states for `eval_horizon` steps. The start states and the
simulator's noise come from the run's `evaluation` seed stream, re-created for
every evaluation: all iterations and all algorithms of one seed face the same
start states and the same noise draws.

The metric is the undiscounted cumulative shaped reward of each episode, as the
paper's figures plot it. A terminal state is absorbing: once reached, it pays its
reward at every remaining step of the horizon, so reaching the goal early is never
worth less than hovering beside it. Success = the goal was reached.
"""

from __future__ import annotations

import numpy as np

from refdop.errors import RefdopError
from refdop.seeding import children, generator


def start_states(sim, n: int, seq: np.random.SeedSequence) -> np.ndarray:
    """The fixed evaluation start states: [n, *state_shape], drawn from Delta."""
    rng = generator(seq)
    return np.stack([sim.reset(rng) for _ in range(n)])


#: child streams of the evaluation seed: start states, noise, one per kind of actor, and
#: the reference planners' of refdop.experiment.probe
EVAL_CHILDREN = ("starts", "noise", "policy", "planner", "probe")


def evaluate(sim, policy, episodes: int, horizon: int, seq: np.random.SeedSequence,
             actor: str = "policy", tick=None, record_states: bool = False
             ) -> dict[str, float | list[float]]:
    """Roll `policy` out from the fixed start states; return the episode metrics.

    `actor` ('policy' or 'planner') picks the stream `policy.act` draws from; the start
    states and the noise draws are the same for both, so a planner and a greedy policy
    face the very same episodes.

    Returns:
        reward: mean over episodes of the cumulative reward (sum over `horizon` steps).
        reward_std: its standard deviation over episodes.
        success: fraction of episodes that reached a terminal state.
        episode_rewards: the per-episode cumulative rewards.
        states: with record_states, the distinct states the episodes were in when they
            acted, [n, *state_shape] (the evaluation states the diagnostics read).
    """
    if actor not in EVAL_CHILDREN[2:4]:
        raise RefdopError(f"actor must be 'policy' or 'planner', got {actor!r}")
    kids = children(seq, len(EVAL_CHILDREN))
    starts_seq, noise_seq, policy_seq = kids[0], kids[1], kids[EVAL_CHILDREN.index(actor)]
    states = start_states(sim, episodes, starts_seq)
    noise_rng, policy_rng = generator(noise_seq), generator(policy_seq)
    total = np.zeros(episodes)
    done = np.zeros(episodes, bool)
    goal_reward = np.zeros(episodes)
    seen = []
    for _ in range(horizon):
        if record_states:
            seen.append(states[~done])
        # Every episode steps every time, finished or not, so that the noise draws of
        # each episode do not depend on when the others finish.
        actions = np.asarray(policy.act(states, policy_rng), np.int64)
        nxt, r, term = sim.step_batch(states, actions, noise_rng)
        total += np.where(done, goal_reward, r)
        states = np.where(done.reshape((-1,) + (1,) * (states.ndim - 1)), states, nxt)
        newly = term & ~done
        goal_reward[newly] = r[newly]
        done |= term
        if tick is not None:  # one step of every episode: progress for long evaluations
            tick()
    out = {"reward": float(total.mean()), "reward_std": float(total.std()),
           "success": float(done.mean()), "episode_rewards": [float(x) for x in total]}
    if record_states:
        out["states"] = np.unique(np.concatenate(seen), axis=0)
    return out
