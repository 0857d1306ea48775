"""Stack expert: pick-and-place twice (red onto blue, green onto red)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from worker.experts.base import ExpertParams, Observation, Phase, ScriptedExpert
from worker.experts.lift import grasp_pose

HALF = 0.02


def pick_and_place(
    obj: str, onto: str, dz_place: float, half: float = HALF, clear: float = 0.10
) -> list[Phase]:
    """Phases that pick `obj` from above and set it down with its centre `dz_place` above `onto`'s."""

    def above(o: Observation) -> tuple[np.ndarray, np.ndarray]:
        return grasp_pose(o, obj, dz=clear)

    def at(o: Observation) -> tuple[np.ndarray, np.ndarray]:
        return grasp_pose(o, obj, dz=0.005)

    def hold(o: Observation) -> tuple[np.ndarray, np.ndarray]:
        return o.ee_pos, o.ee_quat

    def up(o: Observation) -> tuple[np.ndarray, np.ndarray]:
        return o.ee_pos + np.array([0.0, 0.0, clear]), o.ee_quat

    def over(o: Observation) -> tuple[np.ndarray, np.ndarray]:
        p = o.pos(onto) + np.array([0.0, 0.0, dz_place + clear])
        return p, o.ee_quat

    def down(o: Observation) -> tuple[np.ndarray, np.ndarray]:
        # where the held object's centre should go, shifted by how it sits in the hand
        grip = o.pos(obj) - o.ee_pos
        goal = o.pos(onto) + np.array([0.0, 0.0, dz_place + 0.004]) - grip
        return goal, o.ee_quat

    return [
        Phase(f"above {obj}", above, closed=False, tol=0.015),
        Phase(f"descend to {obj}", at, closed=False, tol=0.008),
        Phase(f"grasp {obj}", hold, closed=True, tol=1.0, settle=8),
        Phase(f"lift {obj}", up, closed=True, tol=0.02),
        Phase(f"over {onto}", over, closed=True, tol=0.01, settle=3),
        Phase(f"lower {obj}", down, closed=True, tol=0.006, max_ticks=80),
        Phase(f"release {obj}", hold, closed=False, tol=1.0, settle=6),
        Phase(f"retreat from {obj}", up, closed=False, tol=0.03),
    ]


class StackExpert(ScriptedExpert):
    def __init__(self, params: ExpertParams | None = None, **kw: float) -> None:
        super().__init__(params or ExpertParams(**kw))  # type: ignore[arg-type]

    def phases(self) -> Sequence[Phase]:
        return [*pick_and_place("red", "blue", 2 * HALF), *pick_and_place("green", "red", 2 * HALF)]


class WrongOrderStackExpert(StackExpert):
    """The negative case: green onto blue first, then red onto green (the colours reversed)."""

    def phases(self) -> Sequence[Phase]:
        return [*pick_and_place("green", "blue", 2 * HALF), *pick_and_place("red", "green", 2 * HALF)]
