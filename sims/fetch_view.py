"""The fetch scene's pictures: three orthographic views of an overlooking camera.

Panels: top (x right, +y up), side (x right, z up) and front (-y right, z up), each a
square of `size` pixels covering `VIEW`. `Fetch.observe_u8` stacks the three panels
as three grey channels; `Fetch.render_rgb` puts them side by side in colour.
"""

from __future__ import annotations

#: the camera's field, metres: x in [-0.25, 1.15], y in [-0.7, 0.7], z in [-0.25, 1.15]
#: (every joint of every valid pose lies in x in [-0.24, 0.90], z in [0, 0.73])
VIEW = (-0.25, 0.7, 1.15, 1.4)  # x_min, y_max, z_max, side length
GRIPPER = 0.2  # half-length of the gripper bar drawn through the end-effector, metres
GLASS_RADIUS, GLASS_HEIGHT = 0.04, 0.18  # drawn at least 0.08 m above its grasp point


def mapper(size: int):
    """World -> pixel maps for a panel of `size` pixels: col(x) of the top and side
    views, col_y(y) = row of the top view = col of the front view, row(z)."""
    x0, y1, z1, side = VIEW
    f = size / side
    return (lambda x: (x - x0) * f), (lambda y: (y1 - y) * f), (lambda z: (z1 - z) * f)


def draw_scene(draw, size, panels, fills, plant, target):
    """Table, plant and glass; panels = (top, side, front) upper-left corners,
    fills = (table, plant, glass); plant (x, y, radius, height), target (x, y, z)."""
    col, col_y, row = mapper(size)
    (x, y, r, h), (gx, gy, gz), gr = plant, target, GLASS_RADIUS
    (tc, tr), (sc, sr), (fc, fr) = panels
    table_fill, plant_fill, glass_fill = fills
    draw.ellipse((tc + col(x - r), tr + col_y(y + r), tc + col(x + r), tr + col_y(y - r)),
                 fill=plant_fill)
    draw.ellipse((tc + col(gx - gr), tr + col_y(gy + gr), tc + col(gx + gr),
                  tr + col_y(gy - gr)), fill=glass_fill)
    for c, rr, f, lo, hi, glo, ghi in ((sc, sr, col, x - r, x + r, gx - gr, gx + gr),
                                       (fc, fr, col_y, y + r, y - r, gy + gr, gy - gr)):
        draw.line((c, rr + row(0.0), c + size - 1, rr + row(0.0)), fill=table_fill)
        draw.rectangle((c + f(lo), rr + row(h), c + f(hi), rr + row(0.0)), fill=plant_fill)
        draw.rectangle((c + f(glo), rr + row(max(GLASS_HEIGHT, gz + 0.08)), c + f(ghi),
                        rr + row(0.0)),
                       fill=glass_fill)


def draw_arm(draw, size, panels, pixels, fills, width):
    """The arm from `Fetch._arm_pixels`; fills = (plane, chain, gripper)."""
    chain, plane, (yx, yy), (px, py), top = pixels
    (tc, tr), (sc, sr), (fc, fr) = panels
    plane_fill, chain_fill, grip_fill = fills
    ex, ez = chain[-1]
    base_col, ground = mapper(size)[0](0.0), mapper(size)[2](0.0)
    draw.line((tc + base_col, tr + plane, tc + ex, tr + plane), fill=plane_fill, width=width)
    draw.line((tc + ex - yx, tr + plane - yy, tc + ex + yx, tr + plane + yy),
              fill=grip_fill, width=width)
    draw.line([(sc + c, sr + r) for c, r in chain], fill=chain_fill, width=2 * width)
    draw.line((sc + ex - px, sr + ez - py, sc + ex + px, sr + ez + py), fill=grip_fill,
              width=width)
    draw.line((fc + plane, fr + top, fc + plane, fr + ground), fill=plane_fill, width=width)
    draw.rectangle((fc + plane - width, fr + ez - width, fc + plane + width,
                    fr + ez + width), fill=grip_fill)
