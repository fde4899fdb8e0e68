"""The handover robot's head camera (a pinhole model) and the pictures drawn from it.

Camera model: the camera sits on the robot's head at height `HEAD_Z` above the body
centre and looks along yaw = heading + pan, pitched down by the tilt angle tau. Its
orthonormal frame is

    forward f = (cos yaw cos tau, sin yaw cos tau, -sin tau)
    right   r = (sin yaw, -cos yaw, 0)
    up      u = (cos yaw sin tau, sin yaw sin tau, cos tau)

A world point p, with v = p - c, has depth d = v.f and normalised image coordinates

    x_n = (v.r) / (d tan(FOV/2)),   y_n = (v.u) / (d tan(FOV/2))

(x_n, y_n in [-1, 1] inside the square image, (0, 0) its centre; pixel col =
S/2 (1 + x_n), row = S/2 (1 - y_n)). Points with d <= `NEAR` are not seen.
"""

from __future__ import annotations

import math

from numba import njit

HEAD_Z = 0.55
FOV = math.radians(90.0)
TAN_HALF = math.tan(FOV / 2)
NEAR = 0.05
HUMAN_RADIUS, HUMAN_HEIGHT = 0.15, 1.5

WALL, FLOOR = (205, 205, 212), (120, 108, 96)
HUMAN, BALL = (50, 80, 200), (220, 40, 40)
HANDS = ((40, 190, 60), (235, 200, 30))  # right, left


@njit(cache=True)
def camera_frame(x, y, cy, sy, ct, st, head_z):
    """The camera's (centre, forward, right, up) for a robot at (x, y), with cy, sy the
    cosine and sine of its yaw and ct, st those of its tilt."""
    return ((x, y, head_z), (cy * ct, sy * ct, -st), (sy, -cy, 0.0), (cy * st, sy * st, ct))


@njit(cache=True)
def project(cam, p, tan_half, near):
    """(x_n, y_n, depth) of world point p (module docstring); x_n = y_n = 0 if unseen.
    The reward's camera term and the picture both project through it."""
    c, f, r, u = cam
    vx, vy, vz = p[0] - c[0], p[1] - c[1], p[2] - c[2]
    d = vx * f[0] + vy * f[1] + vz * f[2]
    if d <= near:
        return 0.0, 0.0, d
    k = 1.0 / (d * tan_half)
    return (vx * r[0] + vy * r[1]) * k, (vx * u[0] + vy * u[1] + vz * u[2]) * k, d


#: the same function, called from Python without the dispatcher (the picture's dozen
#: projections would otherwise cost more than drawing it)
_project_py = getattr(project, "py_func", project)


def _project(cam, p):
    return _project_py(cam, p, TAN_HALF, NEAR)


def draw_view(draw, size: int, cam, tau: float, human, ball, hands, closed,
              holder: int, ball_radius: float, hand_radius: float) -> None:
    """The egocentric picture: wall and floor, then the human, the ball and the robot's
    hands, farthest first. human (x, y); ball and hands (x, y, z) world points."""
    half = size / 2

    def px(xn, yn):
        return half * (1.0 + xn), half * (1.0 - yn)

    horizon = half * (1.0 - math.tan(tau) / TAN_HALF)
    draw.rectangle((0, 0, size, size), fill=WALL)
    draw.rectangle((0, horizon, size, size), fill=FLOOR)
    items = []
    # the human: a box of width 2 HUMAN_RADIUS facing the camera, clipped at the near plane
    _, f, r, _ = cam
    hx, hy = human
    _, _, d_feet = _project(cam, (hx, hy, 0.0))
    if d_feet > 2 * NEAR:  # depth at height z is d_feet + z f_z: keep it above 2 NEAR
        top = HUMAN_HEIGHT if f[2] > -1e-9 else min(HUMAN_HEIGHT, (d_feet - 2 * NEAR) / -f[2])
        corners = []
        for z, sides in ((0.0, (-1, 1)), (top, (1, -1))):
            for sgn in sides:
                xn, yn, _ = _project(cam, (hx + sgn * HUMAN_RADIUS * r[0],
                                          hy + sgn * HUMAN_RADIUS * r[1], z))
                corners.append(px(xn, yn))
        items.append((d_feet, "poly", corners, HUMAN))
        if holder == 0:
            xn, yn, d = _project(cam, (hx, hy, 1.1))
            bx, by, bd = _project(cam, ball)
            if d > NEAR and bd > NEAR:
                items.append((d, "line", (*px(xn, yn), *px(bx, by)), HUMAN))
    xn, yn, d = _project(cam, ball)
    if d > NEAR:
        items.append((d, "disc", (*px(xn, yn), max(1.0, half * ball_radius / (d * TAN_HALF))),
                      BALL))
    for j in range(2):
        xn, yn, d = _project(cam, hands[j])
        if d > NEAR:
            rad = max(2.0, half * hand_radius / (d * TAN_HALF))  # >= 2 px: ring != disc
            items.append((d, "disc" if closed[j] else "ring", (*px(xn, yn), rad), HANDS[j]))
    items.sort(key=lambda it: -it[0])
    for _, kind, geo, colour in items:
        if kind == "poly":
            draw.polygon(geo, fill=colour)
        elif kind == "line":
            draw.line(geo, fill=colour, width=max(1, size // 32))
        else:
            x, y, rad = geo
            box = (x - rad, y - rad, x + rad, y + rad)
            if kind == "disc":
                draw.ellipse(box, fill=colour)
            else:
                draw.ellipse(box, outline=colour, width=max(1, size // 32))


def draw_map(draw, size: int, room: float, robot, yaw: float, human, ball, hands,
             closed, robot_radius: float) -> None:
    """A top-down map for people: room, human, ball, robot with heading and camera wedge.
    robot (x, y, heading); human (x, y); ball and hands (x, y, z)."""
    s = size / room

    def pt(x, y):
        return x * s, size - y * s

    def disc(x, y, rad, **kw):
        (a, b) = pt(x, y)
        draw.ellipse((a - rad * s, b - rad * s, a + rad * s, b + rad * s), **kw)

    draw.rectangle((0, 0, size, size), fill=(240, 238, 230), outline=(90, 90, 90), width=2)
    for i in range(1, int(room * 10)):
        draw.line((*pt(i / 10, 0), *pt(i / 10, room)), fill=(225, 222, 214))
        draw.line((*pt(0, i / 10), *pt(room, i / 10)), fill=(225, 222, 214))
    disc(*human, HUMAN_RADIUS, fill=HUMAN)
    x, y, heading = robot
    for side in (-1, 1):
        a = yaw + side * FOV / 2
        draw.line((*pt(x, y), *pt(x + 0.8 * math.cos(a), y + 0.8 * math.sin(a))),
                  fill=(160, 160, 160))
    disc(x, y, robot_radius, fill=(150, 150, 160), outline=(40, 40, 40))
    draw.line((*pt(x, y), *pt(x + robot_radius * math.cos(heading),
                               y + robot_radius * math.sin(heading))), fill=(20, 20, 20), width=3)
    for j in range(2):
        hx, hy, _ = hands[j]
        disc(hx, hy, 0.03, fill=HANDS[j] if closed[j] else None, outline=HANDS[j], width=2)
    disc(ball[0], ball[1], 0.04, fill=BALL)
