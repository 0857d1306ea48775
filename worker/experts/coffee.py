"""Coffee expert: pod from the table into the holder; push the lid over from behind, press it shut."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from worker.experts.base import DOWN, ExpertParams, Observation, Phase, ScriptedExpert
from worker.experts.drawers import hold, pick, up_to


class CoffeeExpert(ScriptedExpert):
    def __init__(self, params: ExpertParams | None = None, **kw: float) -> None:
        super().__init__(params or ExpertParams(**kw))  # type: ignore[arg-type]

    def phases(self) -> Sequence[Phase]:
        from worker.tasks import coffee as c

        floor, hinge = c.holder_floor(), c.hinge_pos()
        carry = hinge[2] + 0.16  # clears the open lid (its top ~9 cm above the hinge)

        def over_holder(o: Observation) -> tuple[np.ndarray, np.ndarray]:
            grip = o.pos("pod") - o.ee_pos
            return np.array([floor[0] - grip[0], floor[1] - grip[1], carry]), DOWN

        def into_holder(o: Observation) -> tuple[np.ndarray, np.ndarray]:
            grip = o.pos("pod") - o.ee_pos
            goal = floor + np.array([0.0, 0.0, c.POD_HH + 0.006]) - grip
            return goal, DOWN

        def at(dx: float, dz: float):
            return lambda o: (hinge + np.array([dx, 0.0, dz]), DOWN)

        return [
            *pick("pod", dz=0.003, lift_to=carry, yaw=lambda o: 0.0),
            Phase("over the holder", over_holder, closed=True, tol=0.01, settle=3),
            # re-read every tick (track): the held pod's own offset to the holder drives the hand
            Phase("pod into the holder", into_holder, closed=True, tol=0.006, max_ticks=80, track=True),
            Phase("release the pod", hold, closed=False, tol=1.0, settle=6),
            Phase("up from the holder", up_to(carry), closed=False, tol=0.02),
            Phase("behind the lid, high", at(0.06, 0.16), closed=True, tol=0.015),
            Phase("behind the lid", at(0.06, 0.055), closed=True, tol=0.01),
            Phase("push the lid over", at(-0.03, 0.055), closed=True, tol=0.012, max_ticks=80),
            Phase("above the lid", at(-0.05, 0.09), closed=True, tol=0.015),
            Phase("press the lid shut", at(-0.05, 0.04), closed=True, tol=0.01, settle=5, max_ticks=60),
            Phase("up from the lid", at(-0.05, 0.12), closed=True, tol=0.02),
        ]


class NoLidCoffeeExpert(CoffeeExpert):
    """The negative case: the pod goes in, the lid stays open."""

    def phases(self) -> Sequence[Phase]:
        return list(super().phases())[:8]
