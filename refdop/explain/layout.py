"""The search tree of one frame as plain shapes, painted as SVG (the page) or by matplotlib
(the Markdown twin), so that both draw the same picture from the same numbers.

A frame's tree (refdop.explain.data.tree_view) is drawn top-down: one box per slot (a
node reached along the call's paths: node id, visits N, mean return V) and, under every
node the call searched, a strip of all A actions: grey = outside the candidate set
(pruned by Eq. 2), white = a candidate never tried (eta = 0, Eq. 3 scores it +inf),
blue = a candidate tried, darker with more visits eta. The executed edge leaves its
action's cell, labelled with the action, eta(s, a) and Q_theta(s, a).
"""

from __future__ import annotations

import math

BOX_W, BOX_H, SLOT_W, GAP, MARGIN = 184, 34, 214, 58, 12
PRUNED, UNTRIED, TRIED, EDGE, CHOSEN = "#d9d9d9", "#ffffff", "#2b5fa8", "#555555", "#c0392b"


def fmt(x, digits: int = 4) -> str:
    """A number for people: 4 significant digits, +inf / -inf, '-' for nan or None."""
    if x is None:
        return "-"
    if isinstance(x, (bool, int)):
        return str(x)
    x = float(x)  # also the strings "inf", "-inf", "nan" of the data dict
    if math.isnan(x):
        return "-"
    if math.isinf(x):
        return "+inf" if x > 0 else "-inf"
    return f"{x:.{digits}g}"


def strip_legend(A: int) -> str:
    """How to read an action strip, in words."""
    cols, rows, _ = strip_shape(A)
    where = (f"action a in row a // {cols}, column a % {cols}" if rows > 1 else
             "action a in column a")
    nav = (" (nav: a = m0 + 5 m1 + 25 m2, so a row is one move of robot 2, and the 25 "
           "columns are robot 0's move plus 5 times robot 1's)" if A == 125 else "")
    return (f"Under each node the call searched, one cell per action, {where}{nav}: grey = "
            "pruned by Eq. 2 (outside the candidate set), white = a candidate never tried "
            "(η = 0: Eq. 3 scores it +inf), blue = tried, darker with more visits η; red "
            "outline = the executed action, whose edge is labelled with η(s, a) and Q_θ(s, a). "
            "N = visits of a node, V = its mean backed-up return. Hover a cell for its numbers.")


def strip_shape(A: int) -> tuple[int, int, int]:
    """(columns, rows, cell pixels) of an action strip: at most 25 columns (nav: one row
    per move of robot 2, a = m0 + 5 m1 + 25 m2)."""
    cols = min(A, 25)
    rows = -(-A // cols)
    return cols, rows, max(7, min(17, (BOX_W - 8) // cols))


def _blend(t: float) -> str:
    """White -> TRIED as t goes 0 -> 1."""
    lo, hi = (0xE8, 0xF0, 0xFA), (0x2B, 0x5F, 0xA8)
    return "#" + "".join(f"{int(a + (b - a) * t):02x}" for a, b in zip(lo, hi, strict=True))


def _positions(slots: list[dict]) -> dict[int, float]:
    """x (in slot units) of every slot: leaves left to right in depth-first order,
    a parent centred over its children."""
    kids: dict[int, list[int]] = {}
    for s in slots[1:]:
        kids.setdefault(s["parent"], []).append(s["id"])
    x: dict[int, float] = {}
    leaf = [0]

    def place(i: int) -> float:
        if i not in kids:
            x[i] = leaf[0]
            leaf[0] += 1
        else:
            xs = [place(k) for k in kids[i]]
            x[i] = (xs[0] + xs[-1]) / 2
        return x[i]

    place(0)
    return x


def tree_shapes(view: dict, names: list[str], label: str) -> tuple[list[dict], int, int]:
    """(shapes, width, height) of one frame's tree view; shapes are dicts with kind
    'rect' (x, y, w, h, fill, stroke, sw, title), 'text' (x, y, s, size, anchor, fill,
    bold) or 'line' (x1, y1, x2, y2, stroke, sw)."""
    A = len(names)
    cols, rows, cell = strip_shape(A)
    level = BOX_H + rows * cell + GAP
    slots, nodes = view["slots"], view["nodes"]
    xs = _positions(slots)
    out: list[dict] = [dict(kind="text", x=MARGIN, y=16, s=label, size=13, anchor="start",
                            fill="#222", bold=True)]
    chosen: dict[int, list[dict]] = {}
    for s in slots[1:]:
        chosen.setdefault(s["parent"], []).append(s)
    top = 28
    cx = {s["id"]: MARGIN + xs[s["id"]] * SLOT_W + BOX_W / 2 for s in slots}
    cy = {s["id"]: top + s["depth"] * level for s in slots}
    for s in slots:
        i, n = s["id"], s["node"]
        x0, y0 = cx[i] - BOX_W / 2, cy[i]
        info = nodes.get(str(n), {})
        term = " (terminal)" if info.get("terminal") else ""
        out.append(dict(kind="rect", x=x0, y=y0, w=BOX_W, h=BOX_H, fill="#fffbe6" if i else
                        "#fdebd0", stroke="#444", sw=1, title=f"node {n}"))
        head = f"node {n}{term}" if n >= 0 else "new node"
        out.append(dict(kind="text", x=x0 + 5, y=y0 + 14, s=head, size=11, anchor="start",
                        fill="#222", bold=True))
        out.append(dict(kind="text", x=x0 + 5, y=y0 + 28, s=f"N={info.get('visits', 0)}  "
                        f"V={fmt(info.get('mean'))}", size=11, anchor="start", fill="#222",
                        bold=False))
        if "eta" not in info:
            continue
        sx0, sy0 = cx[i] - cols * cell / 2, y0 + BOX_H + 3
        eta = info["eta"]
        top_eta = max(max(eta), 1)
        picked = {c["action"] for c in chosen.get(i, [])}
        for a in range(A):
            r, c = divmod(a, cols)
            if not info["candidate"][a]:
                fill = PRUNED
            elif eta[a] == 0:
                fill = UNTRIED
            else:
                fill = _blend(math.log1p(eta[a]) / math.log1p(top_eta))
            tip = (f"{names[a]}: eta={eta[a]}  Q={fmt(info['q'][a])}  "
                   f"mean return={fmt(info['edge_mean'][a])}"
                   + ("" if info["candidate"][a] else "  (pruned by Eq. 2)"))
            out.append(dict(kind="rect", x=sx0 + c * cell, y=sy0 + r * cell, w=cell - 1,
                            h=cell - 1, fill=fill, stroke=CHOSEN if a in picked else "#8899aa",
                            sw=2 if a in picked else 0.5, title=tip))
        for ch in chosen.get(i, []):
            a = ch["action"]
            r, c = divmod(a, cols)
            x1, y1 = sx0 + c * cell + cell / 2, sy0 + (r + 1) * cell
            x2, y2 = cx[ch["id"]], cy[ch["id"]]
            out.append(dict(kind="line", x1=x1, y1=y1, x2=x2, y2=y2, stroke=CHOSEN, sw=1.6))
            lx, ly = (x1 + x2) / 2 + 4, (y1 + y2) / 2
            out.append(dict(kind="text", x=lx, y=ly - 2, s=names[a], size=10, anchor="start",
                            fill=CHOSEN, bold=True))
            out.append(dict(kind="text", x=lx, y=ly + 10, s=f"eta={eta[a]}  Q={fmt(info['q'][a])}",
                            size=10, anchor="start", fill="#333", bold=False))
    width = int(MARGIN * 2 + (max(xs.values()) + 1) * SLOT_W + 60)
    height = int(top + (max(s["depth"] for s in slots) + 1) * level)
    return out, max(width, 330), height


def _esc(s: str) -> str:
    return (str(s).replace("&", "&amp;").replace("<", "&lt;").replace(">", "&gt;")
            .replace('"', "&quot;"))


def svg(shapes: list[dict], width: int, height: int, cls: str = "tree") -> str:
    """The shapes as an inline <svg> element (a <title> per rectangle: its numbers)."""
    parts = [f'<svg class="{cls}" width="{width}" '
             f'height="{height}" viewBox="0 0 {width} {height}" role="img">']
    for s in shapes:
        if s["kind"] == "rect":
            parts.append(f'<rect x="{s["x"]:.1f}" y="{s["y"]:.1f}" width="{s["w"]:.1f}" '
                         f'height="{s["h"]:.1f}" fill="{s["fill"]}" stroke="{s["stroke"]}" '
                         f'stroke-width="{s["sw"]}"><title>{_esc(s["title"])}</title></rect>')
        elif s["kind"] == "line":
            parts.append(f'<line x1="{s["x1"]:.1f}" y1="{s["y1"]:.1f}" x2="{s["x2"]:.1f}" '
                         f'y2="{s["y2"]:.1f}" stroke="{s["stroke"]}" '
                         f'stroke-width="{s["sw"]}"/>')
        else:
            weight = ' font-weight="bold"' if s["bold"] else ""
            parts.append(f'<text x="{s["x"]:.1f}" y="{s["y"]:.1f}" font-size="{s["size"]}" '
                         f'text-anchor="{s["anchor"]}" fill="{s["fill"]}"{weight}>'
                         f'{_esc(s["s"])}</text>')
    parts.append("</svg>")
    return "".join(parts)


def paint(ax, shapes: list[dict], width: int, height: int) -> None:
    """The shapes on a matplotlib Axes (y pointing down, as in SVG)."""
    from matplotlib.patches import Rectangle

    ax.set_xlim(0, width)
    ax.set_ylim(height, 0)
    ax.axis("off")
    for s in shapes:
        if s["kind"] == "rect":
            ax.add_patch(Rectangle((s["x"], s["y"]), s["w"], s["h"], facecolor=s["fill"],
                                   edgecolor=s["stroke"], linewidth=s["sw"] * 0.6))
        elif s["kind"] == "line":
            ax.plot([s["x1"], s["x2"]], [s["y1"], s["y2"]], color=s["stroke"],
                    linewidth=s["sw"])
        else:
            ax.text(s["x"], s["y"], s["s"], fontsize=s["size"] * 0.62, ha={
                "start": "left", "middle": "center", "end": "right"}[s["anchor"]],
                va="baseline", color=s["fill"], fontweight="bold" if s["bold"] else "normal")
