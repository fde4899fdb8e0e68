"""What the Q-network trains on: mini-batches of transitions (Sec. 3.1, Eq. 1).

    Batch        B transitions, ready for QNetwork.td_loss_and_grads
    TrainingSet  what Q_theta.UPDATE reads of D^{0:i} (train.q_update): its size and its
                 seeded mini-batches; refdop.agent.dataset.Dataset is one

The network defines its own input, so that whoever collects transitions (the agent's
D^{0:i}, the DQN baseline's replay buffer) builds Batches for it, and the network
never depends on them.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from typing import Protocol

import numpy as np


@dataclass(frozen=True)
class Batch:
    """A mini-batch of B transitions, ready for QNetwork.td_loss_and_grads.

    Attributes
    ----------
    obs : float32 (B, C, H, W) in [0, 1], the image of s_t (== Simulator.observe).
    actions : int64 (B,), a_t.
    rewards : float64 (B,), r_{t+1} = r(s_t, a_t, s_{t+1}); kept in float64 because the
        TD targets are computed in float64.
    next_obs : float32 (B, C, H, W), the image of s_{t+1}.
    terminals : bool (B,), s_{t+1} is terminal.
    """

    obs: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    next_obs: np.ndarray
    terminals: np.ndarray

    def __len__(self) -> int:
        return len(self.actions)


class TrainingSet(Protocol):
    """D^{0:i} as Q_theta.UPDATE reads it: how many transitions, and the mini-batches of
    `passes` seeded permutations of them (refdop.agent.dataset.Dataset.batches)."""

    def __len__(self) -> int: ...

    def batches(self, batch_size: int, rng: np.random.Generator, passes: int = 1
                ) -> Iterator[Batch]: ...
