"""Binary features phi(s) for TD-search's linear Q (refdop.algorithms.td_search).

Every task's state is a vector of small non-negative integers, so its features are
one-hot blocks: block k is one-hot in state component `columns[k]`, which takes the
values 0 .. dims[k] - 1. Exactly one feature per block is on, so phi(s) is stored
sparsely, as the index list of its active features:

    phi(s) = [offsets[k] + s[columns[k]] for k in blocks]     int64 [n_active]
    offsets[k] = dims[0] + ... + dims[k-1]                     (n_features = sum dims)

and Q(s, a) = w[a] . phi(s) = sum_k w[a, phi(s)_k], one weight vector per action.

Each simulator states its own layout (`Simulator.feature_blocks`, and the "Features"
section of its module docstring): nav one-hot (robot, cell) blocks (48 features),
fetch one block per pose component (58), handover one per state component (173).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from refdop.errors import RefdopError


@dataclass(frozen=True)
class OneHotFeatures:
    """One-hot blocks over state components (see the module docstring).

    Attributes:
        columns: int64 [n_active], the state component of each block.
        dims: int64 [n_active], the number of values of that component.
        offsets: int64 [n_active], the index of each block's first feature.
        names: one name per block.
    """

    columns: np.ndarray
    dims: np.ndarray
    offsets: np.ndarray
    names: tuple[str, ...]

    @classmethod
    def of(cls, blocks: list[tuple[str, int, int]]) -> OneHotFeatures:
        """Blocks (name, state column, number of values), in feature order."""
        dims = np.array([b[2] for b in blocks], np.int64)
        if len(blocks) == 0 or np.any(dims < 1):
            raise RefdopError(f"feature blocks must be non-empty with sizes >= 1, got {blocks!r}")
        offsets = np.concatenate([[0], np.cumsum(dims)[:-1]]).astype(np.int64)
        return cls(np.array([b[1] for b in blocks], np.int64), dims, offsets,
                   tuple(b[0] for b in blocks))

    @property
    def n_features(self) -> int:
        return int(self.dims.sum())

    @property
    def n_active(self) -> int:
        return len(self.dims)

    def index(self, states: np.ndarray) -> np.ndarray:
        """phi(s) as index lists: states [K, *state_shape] -> int64 [K, n_active]."""
        v = np.asarray(states, np.int64)[:, self.columns]
        bad = (v < 0) | (v >= self.dims)
        if bad.any():
            k, j = np.argwhere(bad)[0]
            raise RefdopError(f"state component {int(self.columns[j])} ({self.names[j]}) must "
                              f"be in [0, {int(self.dims[j]) - 1}], got {int(v[k, j])}")
        return v + self.offsets

    def dense(self, states: np.ndarray) -> np.ndarray:
        """phi(s) as 0/1 vectors, float64 [K, n_features] (for tests and readers)."""
        idx = self.index(states)
        out = np.zeros((len(idx), self.n_features))
        np.put_along_axis(out, idx, 1.0, axis=1)
        return out


def features_for(sim) -> OneHotFeatures:
    """The binary features of `sim`: its `feature_blocks()`."""
    return OneHotFeatures.of(list(sim.feature_blocks()))
