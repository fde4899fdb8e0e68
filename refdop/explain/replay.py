"""The tree after every depth step of a traced call, by the search kernel itself.

The kernel's Trace records what each committed step saw, not the tree after it. A
descent is a function of the tree at its start, its row of uniforms U[d] and the Q
tables, nothing else (refdop.search.kernel). So the tree after step h of descent d is
what one Search.run computes with descents = 1 and H = h from the tree after descent
d - 1, handed U[d, :h] (the call's own uniforms) and the Q rows the call read:

    frame (d, h) = Search(H=h, descents=1).run(s_t) on a copy of the tree after d - 1

Every replay is checked against the traced call: its trace must equal the call's trace
row for row, bit for bit, and the last frame's tree the run's tree after the call.
Nothing is re-derived; a disagreement raises ReplayError.
"""

from __future__ import annotations

import copy
import dataclasses
from dataclasses import dataclass

import numpy as np

from refdop.search import Search, SearchResult, Tree
from refdop.search.kernel import Trace


class ReplayError(RuntimeError):
    """A replayed step differs from the traced call (a bug, never bad input)."""


class CallUniforms:
    """Stands in for the Generator that Search.run draws its U from: it hands back the
    traced call's own uniforms U float64 [D', H', W] (Search.run's only draw)."""

    def __init__(self, U: np.ndarray):
        self.U = np.ascontiguousarray(U, np.float64)

    def random(self, shape):
        if tuple(shape) != (1, *self.U.shape):
            raise ReplayError(f"the replay asked for uniforms {tuple(shape)}, holds "
                              f"{self.U.shape}")
        return self.U[None].copy()


@dataclass
class Frame:
    """The tree after step h (1-based) of descent d (0-based), and the replay's result
    (its trace [1, h, ...] and its roll-out transitions)."""

    d: int
    h: int
    tree: Tree
    result: SearchResult


def steps_of(trace: Trace) -> list[tuple[int, int]]:
    """The committed steps (d, h) of a trace, in order (node -1: not reached)."""
    D, H = trace.node.shape
    return [(d, h) for d in range(D) for h in range(1, H + 1) if trace.node[d, h - 1] >= 0]


def _same_trace(replayed: Trace, trace: Trace, d: int, h: int) -> str | None:
    """The first Trace field where replay row 0 differs from the call's descent d, or None."""
    for name in Trace._fields:
        a, b = getattr(replayed, name)[0], getattr(trace, name)[d, :h]
        if name == "backed":
            b = b[:, :h]
        if a.shape != b.shape or not np.array_equal(a, b, equal_nan=a.dtype.kind == "f"):
            return name
    return None


def same_tree(a: Tree, b: Tree) -> str | None:
    """The first array where two trees' used parts differ, or None."""
    if a.n_nodes != b.n_nodes:
        return "n_nodes"
    x, y = a.arrays(), b.arrays()
    for name in x:
        if not np.array_equal(x[name], y[name], equal_nan=x[name].dtype.kind == "f"):
            return name
    return None


def replay(sim, call) -> list[Frame]:
    """One Frame per committed step of the traced call (refdop.explain.record.CallRecord)."""
    trace, U = call.result.trace, call.result.uniforms
    start, frames = call.tree_before, []
    for d, h in steps_of(trace):
        if h == 1 and frames:
            start = frames[-1].tree
        params = dataclasses.replace(call.params, descents=1, H=h, keep_rollouts=True)
        rep = Search(sim, call.rule, params, capacity=1)
        rep.tree = copy.deepcopy(start)
        res = rep.run(call.s_t, call.lam, CallUniforms(U[d:d + 1, :h]), q=call.rows,
                      rollout=call.rollout, qr=call.qr_rows, trace=True)
        bad = _same_trace(res.trace, trace, d, h)
        if bad is not None:
            raise ReplayError(f"replaying descent {d + 1}, depth {h}: trace field {bad!r} "
                              "differs from the traced call")
        frames.append(Frame(d, h, rep.tree, res))
    if frames:
        bad = same_tree(frames[-1].tree, call.tree_after)
        if bad is not None:
            raise ReplayError(f"the replayed tree differs from the run's tree after the call "
                              f"in {bad!r}")
    return frames


def step_rollouts(frames: list[Frame], k: int, M: int, cap: int) -> list[dict]:
    """The M roll-outs of frame k's step: the replay's roll-out transitions past those of
    the step before (same descent), cut where each roll-out ended (a terminal state or
    `cap` steps). Each: actions, rewards, terminal (of the last step), states [n+1, S]."""
    f = frames[k]
    ro = f.result.rollouts
    first = len(frames[k - 1].result.rollouts) if f.h > 1 else 0
    out, i = [], first
    if f.result.trace.t[0, f.h - 1]:
        return out  # s' is terminal: no roll-out, G = V(s')
    for _ in range(M):
        j = i
        while j < len(ro) and j - i < cap:
            j += 1
            if ro.terminals[j - 1]:
                break
        out.append(dict(actions=ro.actions[i:j].copy(), rewards=ro.rewards[i:j].copy(),
                        terminal=bool(j > i and ro.terminals[j - 1]),
                        states=np.concatenate([ro.states[i:j], ro.next_states[j - 1:j]])))
        i = j
    if i != len(ro):
        raise ReplayError(f"step {k}: {len(ro) - i} roll-out transitions left over")
    return out
