"""Experts of the drawer tasks: Cleanup (banana into the open drawer), Mug Cleanup (open, mug in, close)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from worker.experts.base import ExpertParams, Observation, Phase, ScriptedExpert, yaw_quat
from worker.experts.lift import FLOOR
from worker.tasks.objects import HANDLE_OUT


def half_turn_yaw(yaw: float) -> float:
    """A yaw modulo 180° in [-90°, 90°): the equivalent grasp of a bar (two-fold symmetric)."""
    return float((yaw + np.pi / 2) % np.pi - np.pi / 2)


def hold(o: Observation) -> tuple[np.ndarray, np.ndarray]:
    return o.ee_pos, o.ee_quat


def up_to(z: float):
    def goal(o: Observation) -> tuple[np.ndarray, np.ndarray]:
        return np.array([o.ee_pos[0], o.ee_pos[1], max(z, o.ee_pos[2])]), o.ee_quat

    return goal


def handle_pos(o: Observation, inner: tuple[float, float, float], wall: float = 0.01) -> np.ndarray:
    """World position of the drawer's handle bar (from the drawer body's pose)."""
    return o.pos("cabinet_drawer") + np.array([-inner[0] - wall - HANDLE_OUT, 0.0, inner[2] - 0.01])


def bar_grasp(o: Observation, name: str, dz: float) -> tuple[np.ndarray, np.ndarray]:
    p = o.pos(name).copy()
    p[2] = max(p[2] + dz, FLOOR)
    return p, yaw_quat(half_turn_yaw(o.yaw(name)))


def pick(name: str, dz: float = 0.004, clear: float = 0.1, lift_to: float = 0.0, yaw=None) -> list[Phase]:
    def above(o: Observation) -> tuple[np.ndarray, np.ndarray]:
        p, q = bar_grasp(o, name, clear)
        return p, (q if yaw is None else yaw_quat(yaw(o)))

    def at(o: Observation) -> tuple[np.ndarray, np.ndarray]:
        p, q = bar_grasp(o, name, dz)
        return p, (q if yaw is None else yaw_quat(yaw(o)))

    return [
        Phase(f"above {name}", above, closed=False, tol=0.015),
        Phase(f"descend to {name}", at, closed=False, tol=0.008),
        Phase(f"grasp {name}", hold, closed=True, tol=1.0, settle=8),
        Phase(f"lift {name}", up_to(lift_to), closed=True, tol=0.02),
    ]


def drawer_moves(
    inner: tuple[float, float, float], closed_x: float, to_open: float, label: str
) -> list[Phase]:
    """Grasp the handle from above (fingers across the bar), slide the drawer to `to_open`, let go.

    `closed_x`: the drawer body's world x when closed (task geometry)."""
    across = yaw_quat(np.pi / 2)  # fingers sliding along x: across a bar that runs along y

    def above(o: Observation) -> tuple[np.ndarray, np.ndarray]:
        return handle_pos(o, inner) + np.array([0.0, 0.0, 0.08]), across

    def at(o: Observation) -> tuple[np.ndarray, np.ndarray]:
        return handle_pos(o, inner) + np.array([0.0, 0.0, 0.004]), across

    def slide(o: Observation) -> tuple[np.ndarray, np.ndarray]:
        target = handle_pos(o, inner)
        target[0] = closed_x - to_open - inner[0] - 0.01 - HANDLE_OUT
        return target, across

    return [
        Phase(f"above the handle ({label})", above, closed=False, tol=0.015),
        Phase(f"onto the handle ({label})", at, closed=False, tol=0.008),
        Phase(f"grip the handle ({label})", hold, closed=True, tol=1.0, settle=8),
        Phase(f"{label} the drawer", slide, closed=True, tol=0.01, max_ticks=120),
        Phase(f"let go of the handle ({label})", hold, closed=False, tol=1.0, settle=5),
        Phase(
            f"back off ({label})",
            lambda o: (o.ee_pos + np.array([0.0, 0.0, 0.08]), o.ee_quat),
            closed=False,
            tol=0.02,
        ),
    ]


def place_in_drawer(
    name: str, inner: tuple[float, float, float], rest_dz: float, above_z: float, yaw: float
) -> list[Phase]:
    """Carry the held object over the drawer's open part, lower it to `rest_dz` over the floor, release."""
    q = yaw_quat(yaw)

    def spot(o: Observation, z: float | None) -> tuple[np.ndarray, np.ndarray]:
        d = o.pos("cabinet_drawer")
        grip = o.pos(name) - o.ee_pos
        goal = np.array([d[0] - inner[0] + 0.045, d[1], 0.0]) - np.array([grip[0], grip[1], 0.0])
        goal[2] = above_z if z is None else d[2] - inner[2] + rest_dz - grip[2]
        return goal, q

    return [
        Phase(f"carry {name} over the drawer", lambda o: spot(o, None), closed=True, tol=0.012, settle=3),
        Phase(f"lower {name}", lambda o: spot(o, 0.0), closed=True, tol=0.008, max_ticks=80),
        Phase(f"release {name}", hold, closed=False, tol=1.0, settle=6),
        Phase(f"retreat from {name}", up_to(above_z), closed=False, tol=0.02),
    ]


class CleanupExpert(ScriptedExpert):
    def __init__(self, params: ExpertParams | None = None, **kw: float) -> None:
        super().__init__(params or ExpertParams(**kw))  # type: ignore[arg-type]

    def phases(self) -> Sequence[Phase]:
        from worker.tasks import cleanup

        top = cleanup.cabinet_top_z() + 0.06
        return [
            *pick("banana", lift_to=top),
            *place_in_drawer("banana", cleanup.INNER, cleanup.BANANA[2] + 0.012, top, np.pi / 2),
        ]


class DropBesideCleanupExpert(CleanupExpert):
    """The negative case: picks the banana and puts it down on the table in front of the cabinet."""

    def phases(self) -> Sequence[Phase]:
        ps = pick("banana", lift_to=0.95)
        beside = Phase(
            "beside", lambda o: (o.ee_pos + np.array([0.0, -0.12, 0.0]), o.ee_quat), closed=True, tol=0.02
        )
        down = Phase(
            "down",
            lambda o: (np.array([o.ee_pos[0], o.ee_pos[1], FLOOR + 0.005]), o.ee_quat),
            closed=True,
            tol=0.01,
            max_ticks=60,
        )
        return [*ps, beside, down, Phase("release", hold, closed=False, tol=1.0, settle=6)]


class MugCleanupExpert(ScriptedExpert):
    def __init__(self, params: ExpertParams | None = None, **kw: float) -> None:
        super().__init__(params or ExpertParams(**kw))  # type: ignore[arg-type]

    def phases(self) -> Sequence[Phase]:
        from worker.tasks import mug_cleanup as mc

        carry = mc.scene.TABLE_TOP_Z + 2 * (mc.INNER[2] + 0.01) + 2 * mc.MUG_H + 0.08
        top_grasp = mc.MUG_H - 0.016  # TCP below the rim: pads on the upper wall
        return [
            *drawer_moves(mc.INNER, mc.closed_x(), 0.15, "open"),
            *pick("mug", dz=top_grasp, lift_to=carry, yaw=lambda o: 0.0),
            *place_in_drawer("mug", mc.INNER, mc.MUG_H + 0.012, carry, 0.0),
            *drawer_moves(mc.INNER, mc.closed_x(), -0.01, "close"),
        ]


class LeaveOpenMugCleanupExpert(MugCleanupExpert):
    """The negative case: opens the drawer and puts the mug in, but never closes it."""

    def phases(self) -> Sequence[Phase]:
        return list(super().phases())[:-6]
