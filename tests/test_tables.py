"""QRows: every row computed once, found by its key after the table grows and re-indexes."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from refdop.search import QRows
from sims.nav import Nav


@settings(max_examples=40, deadline=None)
@given(batches=st.lists(st.lists(st.integers(0, 39), min_size=1, max_size=12), min_size=1,
                        max_size=8),
       capacity=st.integers(1, 4))
def test_rows_are_computed_once_and_always_found(batches, capacity):
    sim = Nav()
    rng = np.random.default_rng(0)
    pool = np.stack([sim.reset(rng) for _ in range(40)])
    pool_keys = sim.keys(pool)
    seen: list[int] = []

    def q_fn(states):
        keys = sim.keys(states)
        assert not set(keys.tolist()) & set(seen)  # never a row twice
        seen.extend(keys.tolist())
        return np.stack([np.full(sim.n_actions, float(k % 97)) for k in keys]) + np.arange(
            sim.n_actions) * 1e-3

    rows = QRows(q_fn, sim.n_actions, sim, capacity=capacity)
    added = set()
    for batch in batches:
        rows.fill(pool[batch])
        added |= set(pool_keys[batch].tolist())
        assert rows.n == len(added) == len(set(seen))
        keys = np.array(sorted(added), np.int64)
        found = rows.find(keys)
        assert (found >= 0).all()
        assert np.array_equal(rows.values[found, 0], (keys % 97).astype(float))
        assert np.array_equal(rows.best[found], np.full(len(keys), sim.n_actions - 1))
    absent = np.setdiff1d(pool_keys, np.array(sorted(added), np.int64))
    assert (rows.find(absent) < 0).all()
