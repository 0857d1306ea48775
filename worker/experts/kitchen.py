"""Kitchen expert: bread into the pot, pot to the stove, push the lever on, pot to the mat, lever off."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from worker.experts.base import ExpertParams, Observation, Phase, ScriptedExpert, yaw_quat
from worker.experts.drawers import hold, pick, up_to


def carry_to(part: str, xy, rest_z: float, carry: float) -> list[Phase]:
    """Carry the held `part` over xy(o), lower its centre to rest_z, release, go up."""

    def over(o: Observation) -> tuple[np.ndarray, np.ndarray]:
        grip = o.pos(part) - o.ee_pos
        t = xy(o)
        return np.array([t[0] - grip[0], t[1] - grip[1], carry]), o.ee_quat

    def down(o: Observation) -> tuple[np.ndarray, np.ndarray]:
        grip = o.pos(part) - o.ee_pos
        t = xy(o)
        return np.array([t[0] - grip[0], t[1] - grip[1], rest_z - grip[2]]), o.ee_quat

    return [
        Phase(f"carry {part}", over, closed=True, tol=0.01, settle=3),
        Phase(f"lower {part}", down, closed=True, tol=0.006, max_ticks=80),
        Phase(f"release {part}", hold, closed=False, tol=1.0, settle=6),
        Phase(f"up from {part}", up_to(carry), closed=False, tol=0.02),
    ]


def push_lever(to_on: bool, carry: float) -> list[Phase]:
    from worker.tasks import kitchen as k

    hinge = np.array([k.SWITCH[0], k.SWITCH[1], k.scene.TABLE_TOP_Z + k.SWITCH_BASE_H])
    side = -1.0 if to_on else 1.0  # start on the side the lever leans to, push across
    z = 0.095  # TCP above the hinge: the fingertips (3.5 cm lower) near the lever top (8 cm)

    # fingers sliding along x: one finger's flat face pushes the lever (across y they would let it
    # wedge between them)
    across = yaw_quat(np.pi / 2)

    def at(dx: float, dz: float):
        return lambda o: (hinge + np.array([dx, 0.0, dz]), across)

    label = "on" if to_on else "off"
    return [
        Phase(f"over the switch ({label})", at(side * 0.075, carry - hinge[2]), closed=True, tol=0.015),
        Phase(f"beside the lever ({label})", at(side * 0.075, z), closed=True, tol=0.01),
        Phase(f"switch {label}", at(-side * 0.03, z), closed=True, tol=0.012, max_ticks=60),
        # back off sideways before going up, so the fingers do not drag the lever back
        Phase(f"off the lever ({label})", at(side * 0.05, z), closed=True, tol=0.01, max_ticks=40),
        Phase(f"up from the switch ({label})", at(side * 0.05, carry - hinge[2]), closed=True, tol=0.02),
    ]


class KitchenExpert(ScriptedExpert):
    def __init__(self, params: ExpertParams | None = None, **kw: float) -> None:
        super().__init__(params or ExpertParams(**kw))  # type: ignore[arg-type]

    def phases(self) -> Sequence[Phase]:
        from worker.tasks import kitchen as k

        table = k.scene.TABLE_TOP_Z
        carry = table + 0.2
        pot_grip = k.POT_H - 0.016
        rim = table + 2 * k.POT_H
        return [
            *pick("bread", dz=0.002, lift_to=carry),
            *carry_to("bread", lambda o: o.pos("pot"), rim + 0.03, carry),
            *pick("pot", dz=pot_grip, lift_to=carry, yaw=lambda o: 0.0),
            *carry_to("pot", lambda o: k.STOVE, table + k.POT_H + 0.004, carry),
            *push_lever(True, carry),
            *pick("pot", dz=pot_grip, lift_to=carry, yaw=lambda o: 0.0),
            *carry_to("pot", lambda o: k.MAT, table + k.POT_H + 0.004, carry),
            *push_lever(False, carry),
        ]


class NoBreadKitchenExpert(KitchenExpert):
    """The negative case: every step but the first: the pot travels and the switch flips, no bread."""

    def phases(self) -> Sequence[Phase]:
        return list(super().phases())[8:]
