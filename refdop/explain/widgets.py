"""HTML pieces of the page, each drawn from numbers of the data dict only.

    action_values   Q over all actions: nav's 125 joint actions as five 5 x 5 grids (one
                    per move of robot 2; rows robot 0's move, columns robot 1's), the other
                    tasks as one row per action with a bar
    sorted_q_svg    Eq. 2: every Q(s, a) sorted, the threshold and the admissible set
    loss_svg        Eq. 1's mini-batch losses over the Adam steps of an UPDATE
    table           a plain table
"""

from __future__ import annotations

import html
import math

from .layout import fmt


def esc(s) -> str:
    return html.escape(str(s), quote=True)


def _num(x) -> float:
    return float(x)


def colour(v, lo: float, hi: float) -> tuple[str, str]:
    """(background, text colour) of v on a white-to-blue scale over [lo, hi]."""
    t = 0.5 if hi <= lo else min(max((_num(v) - lo) / (hi - lo), 0.0), 1.0)
    a, b = (0xF4, 0xF8, 0xFC), (0x1F, 0x4E, 0x96)
    bg = "#" + "".join(f"{int(x + (y - x) * t):02x}" for x, y in zip(a, b, strict=True))
    return bg, ("#ffffff" if t > 0.55 else "#111111")


def is_nav(names: list[str]) -> bool:
    return len(names) == 125 and all(n.count("/") == 2 for n in names)


def _finite(values) -> list[float]:
    return [v for v in map(_num, values) if math.isfinite(v)] or [0.0]


def _nav_grids(values, names, marks, lo, hi) -> str:
    moves = [names[m].split("/")[0] for m in range(5)]
    out = ['<div class="navgrids">']
    for g in range(5):
        rows = ['<tr><th class="corner">r0 \\ r1</th>'
                + "".join(f"<th>{esc(m)}</th>" for m in moves) + "</tr>"]
        for r in range(5):
            cells = [f"<th>{esc(moves[r])}</th>"]
            for c in range(5):
                a = r + 5 * c + 25 * g
                bg, fg = colour(values[a], lo, hi)
                cls = " ".join(sorted(marks.get(a, ())))
                cells.append(f'<td class="{cls}" style="background:{bg};color:{fg}" '
                             f'title="{esc(names[a])}: {fmt(values[a])}" data-a="{a}">'
                             f"{fmt(values[a], 3)}</td>")
            rows.append("<tr>" + "".join(cells) + "</tr>")
        out.append(f'<table class="grid"><caption>robot 2: {esc(moves[g])}</caption>'
                   + "".join(rows) + "</table>")
    out.append("</div>")
    return "".join(out)


def _bar_list(columns, names, marks) -> str:
    every = [v for _, vals, *_ in columns for v in _finite(vals)]
    lo, hi = min(every + [0.0]), max(every + [0.0])
    span = hi - lo or 1.0
    head = "<tr><th>a</th><th>action</th>" + "".join(
        f'<th colspan="2">{esc(t)}</th>' for t, *_ in columns) + "</tr>"
    rows = [head]
    for a, name in enumerate(names):
        cls = " ".join(sorted(marks.get(a, ())))
        cells = [f"<td>{a}</td><td>{esc(name)}</td>"]
        for _, vals, *_ in columns:
            v = _num(vals[a])
            w = 0 if not math.isfinite(v) else 100 * abs(v) / span
            left = 100 * (min(v, 0) - lo) / span if math.isfinite(v) else 0
            cells.append(f'<td class="num">{fmt(vals[a])}</td><td class="barcell">'
                         f'<span class="bar" style="margin-left:{left:.1f}%;'
                         f'width:{w:.1f}%"></span></td>')
        rows.append(f'<tr class="{cls}" data-a="{a}">' + "".join(cells) + "</tr>")
    return '<table class="bars">' + "".join(rows) + "</table>"


def action_values(columns: list[tuple], names: list[str],
                  marks: dict[int, set] | None = None) -> str:
    """Q-like rows over all actions (module docstring); columns: (title, values [A]) or
    (title, values, marks of that column's grid); marks: action -> CSS classes."""
    marks = marks or {}
    if not is_nav(names):
        return _bar_list(columns, names, marks)
    parts = []
    for title, vals, *own in columns:
        fin = _finite(vals)
        parts.append(f'<div class="gridset"><h4>{esc(title)} <span class="scale">'
                     f"(white {fmt(min(fin))} to blue {fmt(max(fin))})</span></h4>"
                     + _nav_grids(vals, names, own[0] if own else marks, min(fin), max(fin))
                     + "</div>")
    return "".join(parts)


def sorted_q_svg(q, mask, thresholded, threshold, max_q, extra) -> str:
    """Every Q(s, a) sorted from the largest, one dot each: filled = admissible, hollow =
    pruned, orange = the extra action; lines at max Q and at Eq. 2's threshold."""
    q = [_num(v) for v in q]
    order = sorted(range(len(q)), key=lambda a: (-q[a], a))
    W, Hh, pad = 640, 220, 36
    lo, hi = min(q + [threshold]), max(q + [threshold])
    span = (hi - lo) or 1.0

    def y(v):
        return pad / 2 + (hi - v) / span * (Hh - pad)

    dx = (W - 2 * pad) / max(len(q) - 1, 1)
    out = [f'<svg class="sortedq" width="{W}" '
           f'height="{Hh}" viewBox="0 0 {W} {Hh}">']
    for v, label, col in ((max_q, f"max Q = {fmt(max_q)}", "#1f4e96"),
                          (threshold, f"threshold = {fmt(threshold)}", "#c0392b")):
        out.append(f'<line x1="{pad}" x2="{W - pad}" y1="{y(v):.1f}" y2="{y(v):.1f}" '
                   f'stroke="{col}" stroke-dasharray="4 3"/>')
        out.append(f'<text x="{W - pad}" y="{y(v) - 4:.1f}" text-anchor="end" font-size="11" '
                   f'fill="{col}">{esc(label)}</text>')
    for i, a in enumerate(order):
        fill = "#e67e22" if a == extra else ("#1f4e96" if mask[a] else "#ffffff")
        stroke = "#e67e22" if a == extra else ("#1f4e96" if thresholded[a] else "#999999")
        out.append(f'<circle cx="{pad + i * dx:.1f}" cy="{y(q[a]):.1f}" r="3.2" fill="{fill}" '
                   f'stroke="{stroke}"><title>a={a}: Q={fmt(q[a])}</title></circle>')
    out.append(f'<text x="{pad}" y="{Hh - 4}" font-size="11" fill="#555">actions sorted by '
               "Q (filled: admissible; hollow: pruned; orange: the extra action)</text></svg>")
    return "".join(out)


def loss_svg(losses: list[float], per_pass: int) -> str:
    """Eq. 1's loss of every mini-batch, before its Adam step; ticks where a pass starts."""
    W, Hh, pad = 640, 200, 40
    if not losses:
        return "<p>No Adam step ran.</p>"
    lo, hi = 0.0, max(losses) or 1.0
    dx = (W - 2 * pad) / max(len(losses) - 1, 1)
    pts = " ".join(f"{pad + i * dx:.1f},{pad / 2 + (hi - v) / (hi - lo) * (Hh - pad):.1f}"
                   for i, v in enumerate(losses))
    out = [f'<svg class="loss" width="{W}" height="{Hh}" '
           f'viewBox="0 0 {W} {Hh}">',
           f'<line x1="{pad}" x2="{pad}" y1="{pad / 2}" y2="{Hh - pad / 2}" stroke="#999"/>',
           f'<line x1="{pad}" x2="{W - pad}" y1="{Hh - pad / 2}" y2="{Hh - pad / 2}" '
           'stroke="#999"/>']
    for p in range(0, len(losses), max(per_pass, 1)):
        x = pad + p * dx
        out.append(f'<line x1="{x:.1f}" x2="{x:.1f}" y1="{Hh - pad / 2}" y2="{Hh - pad / 2 + 5}"'
                   ' stroke="#999"/>')
    out.append(f'<polyline points="{pts}" fill="none" stroke="#1f4e96" stroke-width="1.5"/>')
    out.append(f'<text x="{pad + 4}" y="{pad / 2 + 10}" font-size="11" fill="#555">'
               f"L = {fmt(hi)}</text>")
    out.append(f'<text x="{W - pad}" y="{Hh - 4}" font-size="11" text-anchor="end" '
               f'fill="#555">Adam step (ticks: a new pass over D)</text></svg>')
    return "".join(out)


def table(headers: list[str], rows: list[list], cls: str = "") -> str:
    """A table; cells are HTML already (use esc/fmt), a row may be (cells, row class)."""
    out = [f'<table class="{cls}"><tr>' + "".join(f"<th>{h}</th>" for h in headers) + "</tr>"]
    for r in rows:
        cells, rcls = (r if isinstance(r, tuple) else (r, ""))
        out.append(f'<tr class="{rcls}">' + "".join(f"<td>{c}</td>" for c in cells) + "</tr>")
    out.append("</table>")
    return "".join(out)
