"""One root seed per run, split into named, independent child streams.

    root = SeedSequence(seed)
    sim, search, net_init, minibatch, evaluation = root.spawn(5)

No code in refdop or sims touches NumPy's global RNG: every random choice
draws from one of these Generators, passed in explicitly. Numba kernels take the
uniforms they need as arrays drawn from them, so a jitted and a plain-Python run
consume the same numbers.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: The child streams, in spawn order. The order is part of the format: changing it
#: changes every seeded result.
STREAMS = ("sim", "search", "net_init", "minibatch", "evaluation")


@dataclass(frozen=True)
class Streams:
    """The Generators of one run, one per role."""

    sim: np.random.Generator
    search: np.random.Generator
    net_init: np.random.Generator
    minibatch: np.random.Generator
    evaluation: np.random.SeedSequence  # evaluate() derives the same children every time


def make_streams(seed: int) -> Streams:
    """Spawn the named child streams of run seed `seed` (a non-negative integer)."""
    children = np.random.SeedSequence(seed).spawn(len(STREAMS))
    gens = [np.random.Generator(np.random.PCG64(c)) for c in children[:-1]]
    return Streams(*gens, evaluation=children[-1])


def generator(seq: np.random.SeedSequence) -> np.random.Generator:
    """A fresh Generator on `seq`; the same seq always gives the same draws."""
    return np.random.Generator(np.random.PCG64(seq))


def children(seq: np.random.SeedSequence, n: int) -> list[np.random.SeedSequence]:
    """The first n children of `seq`, the same on every call.

    (`seq.spawn(n)` would hand out new children each time it is called.)
    """
    return [np.random.SeedSequence(seq.entropy, spawn_key=(*seq.spawn_key, k),
                                   pool_size=seq.pool_size) for k in range(n)]
