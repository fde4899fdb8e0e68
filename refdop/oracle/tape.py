"""Given draws served as a Generator: a case's input uniforms and integers fed to Python
code that draws from an `rng` (refdop.oracle.cases_select's roll-out policy case).

The search cases need no tape: the search kernel takes its randomness as one block of
uniforms by role (refdop.search.kernel, docs/spec/search.md). A tape here is a dict of
arrays, one entry per draw the code makes, in order:

    op        int64   [n]     0 = random (uniforms in [0, 1)), 1 = integers in [low, high)
    ndim      int64   [n]     0 (a scalar), 1 or 2
    dims      int64   [n, 2]  the shape, padded with -1
    low       int64   [n]     integers only (0 for random)
    high      int64   [n]     integers only (0 for random)
    uniforms  float64 [U]     the values of every random draw, in order, row-major
    integers  int64   [I]     the values of every integers draw, in order, row-major

`Player` serves it back and refuses any call that differs from the next entry, naming
the draw, so code that consumes randomness in another order fails at its first
divergence.
"""

from __future__ import annotations

import numpy as np

from refdop.oracle.suite import OracleError

RANDOM, INTEGERS = 0, 1
OPS = ("random", "integers")


def _shape(size) -> tuple[int, ...]:
    if size is None:
        return ()
    return tuple(int(s) for s in np.atleast_1d(size))


def _bounds(low, high) -> tuple[int, int]:
    return (0, int(low)) if high is None else (int(low), int(high))


class Player:
    """A Generator that serves a tape (module docstring), draw by draw, and checks each call."""

    def __init__(self, tape: dict[str, np.ndarray]):
        self._t = tape
        self._i = 0
        self._next = {RANDOM: 0, INTEGERS: 0}

    def _serve(self, op: int, shape: tuple[int, ...], lo: int, hi: int):
        t, i = self._t, self._i
        asked = f"{OPS[op]}{shape}" + (f" in [{lo}, {hi})" if op == INTEGERS else "")
        if i >= len(t["op"]):
            raise OracleError(f"draw {i}: the tape has only {i} draws; the code asked for {asked}")
        have = tuple(int(d) for d in t["dims"][i, :t["ndim"][i]])
        if (t["op"][i], have) != (op, shape) or (op == INTEGERS and (t["low"][i], t["high"][i])
                                                   != (lo, hi)):
            raise OracleError(f"draw {i}: the tape has {OPS[t['op'][i]]}{have}, the code asked "
                              f"for {asked}")
        n = int(np.prod(shape, dtype=np.int64))
        src = t["uniforms"] if op == RANDOM else t["integers"]
        start = self._next[op]
        self._next[op] += n
        self._i += 1
        v = src[start:start + n].reshape(shape).copy()
        if shape:
            return v
        return float(v) if op == RANDOM else np.int64(v)

    def random(self, size=None):
        return self._serve(RANDOM, _shape(size), 0, 0)

    def integers(self, low, high=None, size=None):
        return self._serve(INTEGERS, _shape(size), *_bounds(low, high))

    def __getattr__(self, name):
        raise AttributeError(f"the tape serves only random() and integers(), not {name}()")

    def finish(self) -> None:
        """OracleError unless every draw of the tape was served."""
        if self._i != len(self._t["op"]):
            raise OracleError(f"the code used {self._i} of the tape's {len(self._t['op'])} draws")
