"""The fetch and handover images, drawn with Pillow as docs/spec/fetch.md and handover.md say.

Written from the documents alone, like oracle_from_spec.py (whose docstring says how to run
it). Both images are defined by Pillow's primitives at float coordinates: exact with the
Pillow version of tests/oracle/provenance.json (handover's on the same libm, too).
"""
import math

import numpy as np
import oracle_from_spec_sims as sims
from PIL import Image, ImageDraw


def fetch_image(s, p):
    S = p["obs_size"]
    tx, ty, tz = p["target"]
    px, py, pr, ph = p["plant"]
    f = S / 1.4
    col = lambda x: (x + 0.25) * f  # noqa: E731
    col_y = lambda y: (0.7 - y) * f  # noqa: E731
    row = lambda z: (1.15 - z) * f  # noqa: E731
    gh = max(0.18, tz + 0.08)
    img = Image.new("L", (S, 3 * S), 0)
    dr = ImageDraw.Draw(img)
    side, front = S, 2 * S
    # the scene
    dr.ellipse([col(px - pr), col_y(py + pr), col(px + pr), col_y(py - pr)], fill=100)
    dr.ellipse([col(tx - 0.04), col_y(ty + 0.04), col(tx + 0.04), col_y(ty - 0.04)], fill=170)
    for off in (side, front):
        dr.line([(0, row(0) + off), (S - 1, row(0) + off)], fill=60)
    dr.rectangle([col(px - pr), row(ph) + side, col(px + pr), row(0) + side], fill=100)
    dr.rectangle([col(tx - 0.04), row(gh) + side, col(tx + 0.04), row(0) + side], fill=170)
    dr.rectangle([col_y(py + pr), row(ph) + front, col_y(py - pr), row(0) + front], fill=100)
    dr.rectangle([col_y(ty + 0.04), row(gh) + front, col_y(ty - 0.04), row(0) + front], fill=170)
    # the arm, from the pose's IK joints
    ix, iy, iz, ip, iw = (int(v) for v in s)
    qs, _ = sims.ik_table()
    pts = sims.joints(qs[ix, iz, ip])
    chain = [(int(np.rint(col(x))), int(np.rint(row(z)))) for x, z in pts]
    e_col, e_row = chain[-1]
    y = sims.FETCH_ORIGIN[1] + sims.FETCH_STEP * iy
    plane = int(np.rint(col_y(y)))
    phi, psi = (ip - 4) * sims.ANGLE, (iw - 4) * sims.ANGLE
    g = 0.2 * S / 1.4
    yaw_bar = (int(np.rint(g * math.cos(psi))), int(np.rint(-g * math.sin(psi))))
    pitch_bar = (int(np.rint(g * math.cos(phi))), int(np.rint(-g * math.sin(phi))))
    top = int(np.rint(row(max(z for _, z in pts))))
    dr.line([(col(0), plane), (e_col, plane)], fill=150)
    dr.line([(e_col - yaw_bar[0], plane - yaw_bar[1]), (e_col + yaw_bar[0], plane + yaw_bar[1])],
            fill=200)
    dr.line([(c, r + side) for c, r in chain], fill=255, width=2)
    dr.line([(e_col - pitch_bar[0], e_row - pitch_bar[1] + side),
             (e_col + pitch_bar[0], e_row + pitch_bar[1] + side)], fill=200)
    dr.line([(plane, top + front), (plane, row(0) + front)], fill=150)
    dr.rectangle([plane - 1, e_row - 1 + front, plane + 1, e_row + 1 + front], fill=200)
    return np.asarray(img, np.uint8).reshape(3, S, S)


WALL, FLOOR, HUMAN, BALL = (205, 205, 212), (120, 108, 96), (50, 80, 200), (220, 40, 40)
HAND_COLOURS = ((40, 190, 60), (235, 200, 30))  # right, left


def handover_image(s, p):
    """obs.handover, step by step as handover.md's "Images" lists it."""
    S = p["obs_size"]
    half = S / 2
    s = [int(v) for v in s]
    img = Image.new("RGB", (S, S))
    dr = ImageDraw.Draw(img)
    dr.rectangle((0, 0, S, S), fill=WALL)
    tau = sims.R10 * s[sims.TILT]
    dr.rectangle((0, half * (1 - math.tan(tau) / sims.TAN_HALF), S, S), fill=FLOOR)

    def pixel(point):
        """The pixel of a world point and its depth (x_n = y_n = 0 when unseen)."""
        _, xn, yn, d = sims.project(s, point)
        return (half * (1 + xn), half * (1 - yn)), d

    _, f, r, _ = sims.camera(s)
    items = []  # (depth key, primitive, geometry, colour), in the spec's listing order
    hx, hy = sims.human_point(s)
    ball = sims.ball_point(s)
    _, d_feet = pixel((hx, hy, 0.0))
    if d_feet > 0.1:
        top = 1.5 if f[2] > -1e-9 else min(1.5, (d_feet - 0.1) / (-f[2]))
        corners = [pixel((hx + (g * 0.15) * r[0], hy + (g * 0.15) * r[1], z))[0]
                   for z, g in ((0.0, -1), (0.0, 1), (top, 1), (top, -1))]
        items.append((d_feet, "polygon", corners, HUMAN))
        if s[sims.HOLDER] == 0:
            (hand_px, d_hand), (ball_px, d_ball) = pixel((hx, hy, 1.1)), pixel(ball)
            if d_hand > 0.05 and d_ball > 0.05:
                items.append((d_hand, "line", [hand_px, ball_px], HUMAN))
    (x, y), d = pixel(ball)
    if d > 0.05:
        rad = max(1, half * 0.04 / (d * sims.TAN_HALF))
        items.append((d, "disc", (x - rad, y - rad, x + rad, y + rad), BALL))
    for side, open_i in ((0, sims.ROPEN), (1, sims.LOPEN)):
        (x, y), d = pixel(sims.hand_point(s, side))
        if d > 0.05:
            rad = max(2, half * 0.03 / (d * sims.TAN_HALF))
            kind = "ring" if s[open_i] else "disc"
            items.append((d, kind, (x - rad, y - rad, x + rad, y + rad), HAND_COLOURS[side]))
    width = max(1, S // 32)
    for _, kind, geo, colour in sorted(items, key=lambda it: -it[0]):  # stable: ties keep order
        if kind == "polygon":
            dr.polygon(geo, fill=colour)
        elif kind == "line":
            dr.line(geo, fill=colour, width=width)
        elif kind == "disc":
            dr.ellipse(geo, fill=colour)
        else:
            dr.ellipse(geo, outline=colour, width=width)
    return np.asarray(img, np.uint8).transpose(2, 0, 1).copy()
