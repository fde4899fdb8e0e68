"""Teach DOP by showing it: one iteration of Algorithm 1 as a page you step through.

    python -m refdop.explain nav --seed 0 --iteration 2 --step 1   # runs/explain-.../index.html
    python -m refdop.explain nav --markdown --out docs             # docs/walkthrough-nav.md

It runs the real harness up to the t-th search call UCT_DOP(s_t) of iteration i, traces
that one call (record.py), reruns the kernel step by step to get the tree after every
depth step and checks each rerun against the trace (replay.py), then records that
iteration's UPDATE as q_update runs it. Every number shown comes from those objects
(data.py), and the page embeds them all as JSON. In the paper's order, the panels:

    the state s_t          observe_u8 (the network's input) beside render_rgb
    Q_theta(s_t, .)        the row the search read; the exact Q* (nav, fetch)
    Eq. 2                  lambda_i, eps_A, the threshold, the admissible set, the draw
    descents               per depth step: Eq. 3's Q + bonus, the choice, roll-outs, backup
    the tree               after every step, pruned actions grey (inline SVG)
    executed               SearchResult.executed, the transitions added to D^i
    UPDATE                 one mini-batch's targets, the loss per Adam step, Q before/after

Reading order of the code next to the paper: docs/reading-guide.md.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

from .data import build
from .images import pictures
from .record import TASKS, Recording, record
from .replay import replay, steps_of


@dataclass
class Walkthrough:
    """A recorded call and UPDATE: `data` (the JSON-able numbers) and `images` (PNGs)."""

    recording: Recording
    data: dict
    images: dict[str, bytes]


def q_star_of(rec: Recording):
    """Q* of the recorded task (refdop.exact.solve_q_star), None where the state space
    cannot be enumerated (handover)."""
    if rec.task not in ("nav", "fetch"):
        return None
    from refdop.exact import solve_q_star

    return solve_q_star(rec.sim, rec.config.gamma, rec.config.terminal)


def explain(task: str, seed: int = 0, iteration: int = 2, step: int = 1, overrides=()
            ) -> Walkthrough:
    """Record, replay and collect the walkthrough of one search call and its UPDATE."""
    rec = record(task, seed, iteration, step, overrides)
    frames = replay(rec.sim, rec.call)
    data = build(rec, frames, q_star_of(rec))
    tr = rec.call.result.trace
    return Walkthrough(rec, data, pictures(rec.sim, rec.call.s_t, rec.call.before, tr,
                                           steps_of(tr)))


def default_out(task: str, seed: int, iteration: int, step: int) -> str:
    return os.path.join("runs", f"explain-{task}-seed{seed}-it{iteration}-step{step}")


def write_html(w: Walkthrough, out_dir: str) -> str:
    """Write out_dir/index.html; returns its path."""
    from .html import page

    os.makedirs(out_dir, exist_ok=True)
    path = os.path.join(out_dir, "index.html")
    with open(path, "w", encoding="utf-8") as fh:
        fh.write(page(w.data, w.images))
    return path


__all__ = ["TASKS", "Walkthrough", "default_out", "explain", "write_html"]
