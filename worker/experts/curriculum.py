"""Curriculum expert: visits the targets in order (position, beam pointing, full pose or tracing).

Each phase is "target k": the goal comes from the target's observed pose, and the phase is over once
the worker reports stage > k (the target latched). Beam pointing keeps the TCP at the height it has at
home, moves it partway over the circle and turns it so its axis runs through the circle's centre.
With `skill` < 1 a participant is slower (speed scales) and noisier (goal noise scales by 1/skill),
the knob a synthetic participant turns (tests, the study's simulations).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from protocol import quat as quatlib
from worker.experts.base import ExpertParams, Observation, Phase, ScriptedExpert
from worker.tasks.curriculum import DOWN, HOME_TCP, Kind, target_name


def pointing_quat(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """The TCP orientation nearest DOWN whose axis (local +z) points from `src` at `dst`."""
    d = np.asarray(dst, float) - np.asarray(src, float)
    d /= np.linalg.norm(d)
    down = np.array([0.0, 0.0, -1.0])  # DOWN's axis
    axis = np.cross(down, d)
    s, c = float(np.linalg.norm(axis)), float(np.dot(down, d))
    turn = np.zeros(3) if s < 1e-9 else axis / s * np.arctan2(s, c)
    return quatlib.normalize(quatlib.mul(quatlib.from_rotvec(turn), DOWN))


class CurriculumExpert(ScriptedExpert):
    def __init__(
        self, kind: Kind, n: int, params: ExpertParams | None = None, skill: float = 1.0, **kw: float
    ) -> None:
        self.kind, self.n = kind, n
        if params is None:
            base = ExpertParams(**kw)  # type: ignore[arg-type]
            params = ExpertParams(
                **{**base.__dict__, "speed": base.speed * skill, "noise": base.noise / max(skill, 0.05)}
            )
        super().__init__(params)

    def phases(self) -> Sequence[Phase]:
        return [self._phase(k) for k in range(self.n)]

    def _phase(self, k: int) -> Phase:
        name = target_name(k)

        def goal(o: Observation) -> tuple[np.ndarray, np.ndarray]:
            p, q = o.objects[name]
            if self.kind == "position":
                return p, DOWN
            if self.kind == "rotation":  # from partway over the circle: a moderate tilt
                src = 0.5 * HOME_TCP + 0.5 * np.array([p[0], p[1], HOME_TCP[2]])
                return src, pointing_quat(src, p)
            if self.kind == "trace":  # from above the path's middle: only the wrist turns
                mid = np.mean([o.objects[target_name(i)][0] for i in range(self.n)], axis=0)
                src = np.array([mid[0], mid[1], HOME_TCP[2]])
                return src, pointing_quat(src, p)
            return p, q

        return Phase(
            f"target {k + 1}",
            goal,
            closed=False,
            tol=0.012 if self.kind in ("position", "pose") else 0.03,
            until=lambda o: o.stage > k,
            max_ticks=300,
        )
