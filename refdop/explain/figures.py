"""The PNG figures of the Markdown twin (matplotlib, Agg), drawn from the data dict only.

    state_png    observe_u8(s_t) enlarged beside render_rgb(s_t)
    values_png   Q over all actions (nav: five 5 x 5 grids per row, one per move of
                 robot 2, with the numbers; otherwise horizontal bars, the numbers being
                 in the Markdown's table), one row per quantity
    eq2_png      Eq. 2: Q sorted, max Q, the threshold, admissible / pruned / extra
    scores_png   Eq. 3 at one node: Q + bonus per candidate (an unvisited one: +inf)
    tree_png     the tree of one frame (refdop.explain.layout, the page's own shapes)
    loss_png     Eq. 1's loss per Adam step of the UPDATE
"""

from __future__ import annotations

import io
import math

import numpy as np

from .layout import fmt, paint, tree_shapes
from .widgets import is_nav


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90)  # no bbox_inches="tight": it draws twice
    _plt().close(fig)
    return buf.getvalue()


def _f(values) -> np.ndarray:
    return np.array([float(v) for v in values])


def state_png(obs: np.ndarray, render: np.ndarray) -> bytes:
    """The two pictures side by side on white (Pillow: no axes to draw)."""
    from PIL import Image

    from .images import png

    h = max(obs.shape[0], render.shape[0])
    canvas = np.full((h, obs.shape[1] + 16 + render.shape[1], 3), 255, np.uint8)
    canvas[:obs.shape[0], :obs.shape[1]] = obs
    canvas[:render.shape[0], obs.shape[1] + 16:] = render[..., :3]
    return png(np.asarray(Image.fromarray(canvas)))


def values_png(rows: list[tuple[str, list]], names: list[str], mark: dict | None = None
               ) -> bytes:
    """rows: (title, values [A]); mark: action -> 'o' (admissible), '.' (pruned), 'x'
    (the extra action), drawn on every grid."""
    plt = _plt()
    from matplotlib.patches import Rectangle

    mark = mark or {}
    if not is_nav(names):
        fig, axes = plt.subplots(1, len(rows), figsize=(3.6 * len(rows), 0.24 * len(names) + 1),
                                 sharey=True, squeeze=False)
        for ax, (title, vals) in zip(axes[0], rows, strict=True):
            v = _f(vals)
            colours = ["#c8c8c8" if mark.get(a) == "." else "#e67e22" if mark.get(a) == "x"
                       else "#1f4e96" for a in range(len(v))]
            ax.barh(range(len(v)), v, color=colours)
            ax.set_yticks(range(len(v)), [f"{a} {n}" for a, n in enumerate(names)], fontsize=7)
            ax.invert_yaxis()
            ax.set_title(title, fontsize=9)
        fig.subplots_adjust(left=0.3, right=0.97)
        return _save(fig)
    moves = [names[m].split("/")[0] for m in range(5)]
    fig, axes = plt.subplots(len(rows), 1, figsize=(13, 2.7 * len(rows)), squeeze=False)
    for r, (title, vals) in enumerate(rows):
        ax = axes[r, 0]
        v = _f(vals).reshape(5, 5, 5)  # [m2, m1, m0]: a = m0 + 5 m1 + 25 m2
        lo, hi = float(v.min()), float(v.max())
        # one image, five 5 x 5 blocks side by side (block g: robot 2's move g; rows robot
        # 0's move, columns robot 1's), a blank column between blocks
        img = np.full((5, 29), np.nan)
        for g in range(5):
            img[:, 6 * g:6 * g + 5] = v[g].T
        ax.imshow(img, cmap="Blues", vmin=lo, vmax=hi)
        for g in range(5):
            ax.text(6 * g + 2, -0.7, f"robot 2: {moves[g]}", ha="center", fontsize=7)
            for i in range(5):
                for j in range(5):
                    a = i + 5 * j + 25 * g
                    x = float(v[g, j, i])
                    dim = mark.get(a) == "."
                    if a in mark:  # pruned: washed out; admissible: outlined
                        ax.add_patch(Rectangle((6 * g + j - 0.5, i - 0.5), 1, 1, linewidth=1.6,
                                               facecolor=(1, 1, 1, 0.8) if dim else "none",
                                               edgecolor="none" if dim else (
                                                   "#e67e22" if mark[a] == "x" else "black")))
                    ax.text(6 * g + j, i, fmt(x, 3) + ("*" if mark.get(a) == "x" else ""),
                            ha="center", va="center", fontsize=6.5,
                            color="#777777" if dim else ("white" if x > (lo + hi) / 2
                                                         else "black"),
                            fontweight="normal" if dim else "bold")
        ax.set_xticks([6 * g + j for g in range(5) for j in range(5)],
                      [moves[j] for g in range(5) for j in range(5)], fontsize=6)
        ax.set_yticks(range(5), moves, fontsize=6)
        ax.set_ylabel("robot 0's move", fontsize=7)
        ax.set_title(f"{title} (columns: robot 1's move; white {fmt(lo)} to blue {fmt(hi)})",
                     fontsize=8, loc="left", pad=14)
        for side in ax.spines.values():
            side.set_visible(False)
    fig.subplots_adjust(left=0.06, right=0.99, top=0.9, bottom=0.08, hspace=0.45)
    return _save(fig)


def eq2_png(e: dict, q: list) -> bytes:
    plt = _plt()
    v = _f(q)
    order = sorted(range(len(v)), key=lambda a: (-v[a], a))
    fig, ax = plt.subplots(figsize=(7, 2.8))
    xs = np.arange(len(v))
    adm = np.array([e["mask"][a] for a in order])
    ax.scatter(xs[adm], v[order][adm], s=14, color="#1f4e96", label="admissible")
    ax.scatter(xs[~adm], v[order][~adm], s=14, facecolors="none", edgecolors="#999999",
               label="pruned")
    if e["extra"] is not None:
        i = order.index(e["extra"])
        ax.scatter([i], [v[e["extra"]]], s=40, color="#e67e22", label="the extra action")
    ax.axhline(float(e["max_q"]), color="#1f4e96", ls="--", lw=0.8)
    ax.axhline(float(e["threshold"]), color="#c0392b", ls="--", lw=0.8,
               label=f"threshold {fmt(e['threshold'])}")
    ax.set_xlabel("actions sorted by Q_theta(s_t, a)", fontsize=8)
    ax.set_ylabel("Q", fontsize=8)
    ax.legend(fontsize=7)
    return _save(fig)


def scores_png(step: dict, names: list[str], top: int = 20) -> bytes:
    """Q (blue) and the bonus e (orange) of the `top` best-scored candidates; an
    unvisited candidate's +inf bonus is drawn as a hatched bar to the axis' end."""
    plt = _plt()
    cand = [a for a, m in enumerate(step["mask"]) if m]
    cand.sort(key=lambda a: (-float(step["scores"][a]), -float(step["value"][a]), a))
    cand = cand[:top]
    q = np.array([float(step["value"][a]) for a in cand])
    b = [float(step["bonus"][a]) for a in cand]
    finite = [x for x in b if math.isfinite(x)]
    cap = max([abs(x) for x in q] + [qq + x for qq, x in zip(q, b, strict=False)
                                      if math.isfinite(x)] + [1.0]) * 1.25
    fig, ax = plt.subplots(figsize=(7, 0.26 * len(cand) + 1.4))
    ys = np.arange(len(cand))
    ax.barh(ys, q, color="#1f4e96")
    for y, qq, x in zip(ys, q, b, strict=True):
        if math.isfinite(x):
            ax.barh(y, x, left=qq, color="#e67e22")
        else:
            ax.barh(y, cap - qq, left=qq, color="#f6c89f", hatch="//", edgecolor="#e67e22")
            ax.text(cap, y, " +inf (eta = 0)", va="center", fontsize=6)
    ax.set_yticks(ys, [("* " if a == step["action"] else "") + f"{a} {names[a]}"
                       for a in cand], fontsize=7)
    ax.invert_yaxis()
    fig.subplots_adjust(left=0.3, right=0.8)
    ax.set_title(f"Eq. 3 at node {step['node']}: a* = {names[step['action']]}"
                 + ("" if finite else " (every candidate unvisited: ties broken by Q)")
                 + "\nblue: Q(s, a); orange: bonus e = C sqrt(log sum eta / eta); "
                 "hatched: +inf (eta = 0)", fontsize=8)
    return _save(fig)


def tree_png(view: dict, names: list[str], label: str) -> bytes:
    plt = _plt()
    shapes, w, h = tree_shapes(view, names, label)
    fig, ax = plt.subplots(figsize=(w / 80, h / 80))
    fig.subplots_adjust(0, 0, 1, 1)
    paint(ax, shapes, w, h)
    return _save(fig)


def loss_png(losses: list[float], per_pass: int) -> bytes:
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7, 2.4))
    ax.plot(range(1, len(losses) + 1), losses, color="#1f4e96", lw=1.2)
    for p in range(0, len(losses), max(per_pass, 1)):
        ax.axvline(p + 0.5, color="#dddddd", lw=0.6)
    ax.set_xlabel("Adam step (grey: a new pass over D^{0:i})", fontsize=8)
    ax.set_ylabel("Eq. 1 loss", fontsize=8)
    return _save(fig)
