"""Task objects built from MjSpec primitives: boxes, cylinders, a drawer cabinet, a mug, a bin.

Every object is a body with named geoms, so task predicates can find it; free objects get a free
joint `<name>_joint`. Articulated parts are real joints (`<name>_slide`, `<name>_hinge`) with a
little damping, so they stay where the robot leaves them. Sizes are half-sizes, in metres.
"""

from __future__ import annotations

from collections.abc import Sequence

import mujoco
import numpy as np

from worker import scene

FRICTION = [1.0, 0.005, 0.0001]
BOX = mujoco.mjtGeom.mjGEOM_BOX
CYL = mujoco.mjtGeom.mjGEOM_CYLINDER
SPHERE = mujoco.mjtGeom.mjGEOM_SPHERE
TABLE = scene.TABLE_TOP_Z

RED = (0.85, 0.15, 0.15, 1.0)
GREEN = (0.15, 0.7, 0.2, 1.0)
BLUE = (0.15, 0.3, 0.85, 1.0)
WOOD = (0.6, 0.45, 0.3, 1.0)
GREY = (0.55, 0.55, 0.58, 1.0)
DARK = (0.2, 0.2, 0.22, 1.0)
YELLOW = (0.95, 0.8, 0.15, 1.0)
WHITE = (0.9, 0.9, 0.88, 1.0)
HANDLE_OUT = 0.08  # a drawer's handle bar stands this far in front of its front (room for a finger)


def free_box(
    spec: mujoco.MjSpec, name: str, pos: Sequence[float], half: Sequence[float], rgba=RED, mass: float = 0.1
) -> mujoco.MjsBody:
    """A free box (geom `<name>_geom`)."""
    body = spec.worldbody.add_body(name=name, pos=list(pos))
    body.add_freejoint(name=f"{name}_joint")
    body.add_geom(
        name=f"{name}_geom",
        type=BOX,
        size=list(half),
        rgba=list(rgba),
        mass=mass,
        friction=FRICTION,
        condim=4,
    )
    return body


def box(
    parent: mujoco.MjsBody, name: str, pos: Sequence[float], half: Sequence[float], rgba=WOOD, **kw
) -> None:
    parent.add_geom(
        name=name, type=BOX, pos=list(pos), size=list(half), rgba=list(rgba), friction=FRICTION, **kw
    )


def cabinet(
    spec: mujoco.MjSpec,
    name: str,
    front_x: float,
    y: float,
    inner: tuple[float, float, float] = (0.09, 0.10, 0.04),
    drawers: int = 2,
    wall: float = 0.01,
) -> mujoco.MjsBody:
    """A cabinet standing on the table, its drawers opening towards the robot (-x).

    The top drawer is `<name>_drawer`, on slide joint `<name>_slide` (0 = closed, up to 2 x inner
    depth open), with a bar handle `<name>_handle` along y in front of it; lower drawers are fixed
    fronts. `inner` is the top drawer's inner half-size (depth x, width y, height z).
    """
    dx, dy, dz = inner
    h = dz + wall  # half-height of one drawer slot
    cx = front_x + dx + wall  # cabinet centre x
    height = drawers * 2 * h
    body = spec.worldbody.add_body(name=name, pos=[cx, y, TABLE])
    # carcass: back, two sides, top, bottom, shelves between the drawers
    box(body, f"{name}_back", [dx + 1.5 * wall, 0, height / 2], [wall / 2, dy + 2 * wall, height / 2])
    for side in (-1, 1):
        box(
            body,
            f"{name}_side{side}",
            [0, side * (dy + 1.5 * wall), height / 2],
            [dx + wall, wall / 2, height / 2],
        )
    box(body, f"{name}_top", [0, 0, height + wall / 2], [dx + 2 * wall, dy + 2 * wall, wall / 2])
    for k in range(drawers - 1):  # the fixed lower drawers: closed fronts
        zc = (2 * k + 1) * h
        box(body, f"{name}_front{k}", [-dx - wall / 2, 0, zc], [wall / 2, dy + wall, h - 0.002], WHITE)
        box(body, f"{name}_shelf{k}", [0, 0, 2 * (k + 1) * h], [dx + wall, dy + wall, wall / 4])
    zt = (2 * drawers - 1) * h  # top drawer centre height (above the table)
    drawer = body.add_body(name=f"{name}_drawer", pos=[0, 0, zt])
    drawer.add_joint(
        name=f"{name}_slide",
        type=mujoco.mjtJoint.mjJNT_SLIDE,
        axis=[-1, 0, 0],
        range=[0, 2 * dx - 0.02],
        damping=8.0,
        armature=0.05,
        frictionloss=0.3,
    )
    box(drawer, f"{name}_drawer_bottom", [0, 0, -dz], [dx, dy, wall / 2], WHITE, mass=0.3)
    box(
        drawer,
        f"{name}_drawer_front",
        [-dx - wall / 2, 0, 0],
        [wall / 2, dy + wall, dz + wall - 0.002],
        WHITE,
        mass=0.1,
    )
    box(drawer, f"{name}_drawer_rear", [dx - wall / 2, 0, 0], [wall / 2, dy, dz], WHITE, mass=0.05)
    for side in (-1, 1):
        box(
            drawer,
            f"{name}_drawer_side{side}",
            [0, side * (dy - wall / 2), 0],
            [dx, wall / 2, dz],
            WHITE,
            mass=0.05,
        )
    # handle: a bar along y, HANDLE_OUT in front of the drawer, on two posts
    hx = -dx - wall - HANDLE_OUT
    box(drawer, f"{name}_handle", [hx, 0, dz - 0.01], [0.008, 0.05, 0.008], DARK, mass=0.02)
    for side in (-1, 1):
        box(
            drawer,
            f"{name}_post{side}",
            [(hx - dx - wall) / 2, side * 0.045, dz - 0.01],  # midway between bar and front
            [HANDLE_OUT / 2, 0.005, 0.005],
            DARK,
            mass=0.01,
        )
    return body


def drawer_interior(x_front: float, inner: tuple[float, float, float]) -> np.ndarray:
    """Centre of the top drawer's floor (cabinet frame offsets) — for goals; callers add the slide."""
    return np.array([x_front + inner[0] + 0.01, 0.0, 0.0])


def mug(
    spec: mujoco.MjSpec,
    name: str,
    pos: Sequence[float],
    radius: float = 0.03,
    half_h: float = 0.04,
    rgba=WHITE,
    segments: int = 10,
    wall: float = 0.005,
) -> mujoco.MjsBody:
    """A free mug: a disc bottom and a ring of thin wall boxes (open on top), with a side handle."""
    body = spec.worldbody.add_body(name=name, pos=list(pos))
    body.add_freejoint(name=f"{name}_joint")
    body.add_geom(
        name=f"{name}_bottom",
        type=CYL,
        pos=[0, 0, -half_h + wall / 2],
        size=[radius, wall / 2, 0],
        rgba=list(rgba),
        mass=0.05,
        friction=FRICTION,
        condim=4,
    )
    seg_half = radius * np.tan(np.pi / segments) + 0.001
    for k in range(segments):
        a = 2 * np.pi * k / segments
        body.add_geom(
            name=f"{name}_wall{k}",
            type=BOX,
            pos=[np.cos(a) * (radius - wall / 2), np.sin(a) * (radius - wall / 2), wall / 2],
            size=[wall / 2, seg_half, half_h - wall / 2],
            euler=[0, 0, a],
            rgba=list(rgba),
            mass=0.01,
            friction=FRICTION,
            condim=4,
        )
    body.add_geom(
        name=f"{name}_handle",
        type=BOX,
        pos=[-(radius + 0.012), 0, 0.005],
        size=[0.012, 0.004, 0.02],
        rgba=list(rgba),
        mass=0.005,
        contype=0,
        conaffinity=0,
    )
    return body


def bin_(
    spec: mujoco.MjSpec,
    name: str,
    pos: Sequence[float],
    half: tuple[float, float, float] = (0.07, 0.07, 0.03),
    rgba=GREY,
    wall: float = 0.005,
) -> mujoco.MjsBody:
    """A fixed open box on the table (floor + four walls); `pos` is its floor centre (x, y)."""
    hx, hy, hz = half
    body = spec.worldbody.add_body(name=name, pos=[pos[0], pos[1], TABLE])
    box(body, f"{name}_floor", [0, 0, wall / 2], [hx, hy, wall / 2], rgba)
    for s in (-1, 1):
        box(body, f"{name}_wx{s}", [s * (hx - wall / 2), 0, hz], [wall / 2, hy, hz], rgba)
        box(body, f"{name}_wy{s}", [0, s * (hy - wall / 2), hz], [hx, wall / 2, hz], rgba)
    return body


def ring(
    parent: mujoco.MjsBody,
    name: str,
    pos: Sequence[float],
    radius: float,
    half_h: float,
    rgba=GREY,
    wall: float = 0.004,
    segments: int = 12,
) -> None:
    """A fixed ring wall (a cup without a floor) of thin boxes, centred at `pos` in `parent`."""
    seg_half = radius * np.tan(np.pi / segments) + 0.001
    for k in range(segments):
        a = 2 * np.pi * k / segments
        r = radius + wall / 2
        box(
            parent,
            f"{name}{k}",
            [pos[0] + np.cos(a) * r, pos[1] + np.sin(a) * r, pos[2]],
            [wall / 2, seg_half, half_h],
            rgba,
            euler=[0, 0, a],
        )
