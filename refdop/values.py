"""The value of a terminal state, one rule for the search, the TD target and the docs.

A terminal state s' (the task solved) is entered with reward r. Two readings
(PAPER_NOTES.md, "Terminal states"), chosen by config.terminal:

    absorbing: s' repeats forever and pays r every step:  V(s') = r / (1 - gamma)
    mask:      nothing follows s':                        V(s') = 0

The search's roll-outs add gamma^k V(s') at a terminal s' (`terminal_value`, a
scalar kernel). The TD target of Eq. 1 at a terminal s' is y = r + gamma V(s'),
which is r / (1 - gamma) (absorbing) or r (mask); `terminal_target` computes it
directly, in the dtype of r, so the network's float32 targets keep their bits.
"""

from __future__ import annotations

import numpy as np
from numba import njit

TERMINAL_MODES = ("absorbing", "mask")


@njit(cache=True)
def terminal_value(r, gamma, absorbing):
    """V(s') of a terminal state entered with reward r: r / (1 - gamma) when absorbing,
    else 0 (float64 scalars)."""
    return r / (1.0 - gamma) if absorbing else 0.0


def terminal_target(r: np.ndarray, gamma: float, mode: str) -> np.ndarray:
    """y = r + gamma V(s') at a terminal s', Eq. 1: r / (1 - gamma) or r (dtype of r)."""
    return r / (1.0 - gamma) if mode == "absorbing" else r
