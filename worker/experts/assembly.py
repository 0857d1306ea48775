"""Three Piece Assembly expert: the T piece by its stem into the base, then the cap over the stem.

Both placements need the held part's yaw lined up with its target (square parts: modulo 90°), so
the carry phase turns the hand by the yaw difference it observes between the part and the target.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from protocol import quat as quatlib
from worker.experts.base import ExpertParams, Observation, Phase, ScriptedExpert
from worker.experts.drawers import hold, up_to
from worker.experts.lift import grasp_pose


def _turn(o: Observation, part: str, target_yaw: float) -> np.ndarray:
    """The hand orientation that brings `part` (held) to `target_yaw` (mod 90°)."""
    dyaw = quatlib.square_yaw(target_yaw - o.yaw(part))
    return quatlib.turn_z(dyaw, o.ee_quat)


def place(part: str, target, target_yaw, carry: float, rest_dz: float) -> list[Phase]:
    """Carry the held `part` over `target(o)`, turn it to `target_yaw(o)`, lower to rest_dz above it."""
    fixed: dict[str, np.ndarray] = {}

    def over(o: Observation) -> tuple[np.ndarray, np.ndarray]:
        q = _turn(o, part, target_yaw(o))
        fixed["q"] = q
        grip = o.pos(part) - o.ee_pos
        t = target(o)
        return np.array([t[0] - grip[0], t[1] - grip[1], carry]), q

    def align(o: Observation) -> tuple[np.ndarray, np.ndarray]:  # re-read after the turn
        grip = o.pos(part) - o.ee_pos
        t = target(o)
        return np.array([t[0] - grip[0], t[1] - grip[1], carry]), fixed["q"]

    def down(o: Observation) -> tuple[np.ndarray, np.ndarray]:
        grip = o.pos(part) - o.ee_pos
        return target(o) + np.array([0.0, 0.0, rest_dz + 0.003]) - grip, fixed["q"]

    return [
        Phase(f"carry {part}", over, closed=True, tol=0.01, settle=4),
        # both re-read the part every tick (track): the held part's own error to its target drives
        # the hand, so a late observation (the wire's latency) or a part that slipped in the fingers
        # is corrected rather than replayed
        Phase(f"line up {part}", align, closed=True, tol=0.003, settle=4, max_ticks=60, track=True),
        Phase(f"lower {part}", down, closed=True, tol=0.005, max_ticks=80, track=True),
        Phase(f"release {part}", hold, closed=False, tol=1.0, settle=6),
        Phase(f"retreat from {part}", up_to(carry), closed=False, tol=0.02),
    ]


def pick_square(part: str, dz: float, carry: float) -> list[Phase]:
    return [
        Phase(f"above {part}", lambda o: grasp_pose(o, part, dz=dz + 0.08), closed=False, tol=0.015),
        Phase(f"descend to {part}", lambda o: grasp_pose(o, part, dz=dz), closed=False, tol=0.006),
        Phase(f"grasp {part}", hold, closed=True, tol=1.0, settle=8),
        Phase(f"lift {part}", up_to(carry), closed=True, tol=0.02),
    ]


class AssemblyExpert(ScriptedExpert):
    def __init__(self, params: ExpertParams | None = None, **kw: float) -> None:
        super().__init__(params or ExpertParams(**kw))  # type: ignore[arg-type]

    def phases(self) -> Sequence[Phase]:
        from worker.tasks import assembly as a

        carry = a.scene.TABLE_TOP_Z + 0.2
        stem_grip = a.FLANGE_HH + 0.032  # TCP above the flange centre: pads on the stem, tips clear
        base = np.array([a.BASE[0], a.BASE[1], a.scene.TABLE_TOP_Z + 0.008])
        return [
            *pick_square("tpiece", stem_grip, carry),
            *place("tpiece", lambda o: base, lambda o: 0.0, carry, a.FLANGE_HH),
            *pick_square("cap", 0.002, carry),
            *place(
                "cap", lambda o: o.pos("tpiece"), lambda o: o.yaw("tpiece"), carry, a.FLANGE_HH + a.CAP_HH
            ),
        ]


class CapFirstAssemblyExpert(AssemblyExpert):
    """The negative case: the cap goes into the base first, then the T piece on the cap."""

    def phases(self) -> Sequence[Phase]:
        from worker.tasks import assembly as a

        carry = a.scene.TABLE_TOP_Z + 0.2
        base = np.array([a.BASE[0], a.BASE[1], a.scene.TABLE_TOP_Z + 0.008])
        return [
            *pick_square("cap", 0.002, carry),
            *place("cap", lambda o: base, lambda o: 0.0, carry, a.CAP_HH),
        ]
