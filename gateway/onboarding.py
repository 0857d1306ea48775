"""The operator's onboarding progress: the curriculum, their scores, what is unlocked, what is next (pure).

The web client's onboarding view asks for it (`progress`, docs/protocol.md) and shows calibration
-> evaluation -> tasks. `progress()` takes the catalog (each task's `task_info.curriculum` says
whether it is a calibration or evaluation task), the gating policy (gateway/gating.py), the
device and the user's profile (protocol/profile.py) and returns the `Progress` message. The next
step it suggests follows the curriculum's order: for the first locked task, its first unmet
evaluation, preceded by the calibration of the same kind if that was never tried; with nothing
locked, the first calibration never tried, then the first evaluation never tried.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from gateway.gating import Policy, Profile, Requirement
from protocol.messages import CurriculumStep, GatedTask, Need, Progress

KIND_ORDER = ("position", "rotation", "pose", "trace")
STAGE_ORDER = ("calibration", "evaluation")


def _curriculum(catalog: Mapping[str, Mapping[str, Any]]) -> list[tuple[str, str, str, float | None]]:
    """(task, stage, kind, time limit) of every curriculum task, calibration first, by kind."""
    out = []
    for task, info in catalog.items():
        c = info.get("curriculum") if isinstance(info, Mapping) else None
        if isinstance(c, Mapping) and c.get("stage") in STAGE_ORDER:
            out.append((task, str(c["stage"]), str(c.get("kind", "")), c.get("time_limit_s")))

    def key(row: tuple[str, str, str, float | None]) -> tuple[int, int, str]:
        kind = KIND_ORDER.index(row[2]) if row[2] in KIND_ORDER else len(KIND_ORDER)
        return STAGE_ORDER.index(row[1]), kind, row[0]

    return sorted(out, key=key)


def _best(profile: Profile, task: str, device: str, any_device: bool = False) -> tuple[float | None, int]:
    if any_device:
        entries = [e for (t, _), e in profile.items() if t == task and e.attempts]
        if not entries:
            return None, 0
        return max(e.best for e in entries), sum(e.attempts for e in entries)
    e = profile.get((task, device))
    return (e.best, e.attempts) if e is not None and e.attempts else (None, 0)


def _need(profile: Profile, req: Requirement, device: str) -> Need:
    best, _ = _best(profile, req.task, device, req.any_device)
    return Need(req.task, req.min_score, best, best is not None and best >= req.min_score, req.any_device)


def progress(
    catalog: Mapping[str, Mapping[str, Any]], policy: Policy, device: str, profile: Profile
) -> Progress:
    rows = _curriculum(catalog)
    steps = []
    for task, stage, kind, limit in rows:
        best, attempts = _best(profile, task, device)
        steps.append(CurriculumStep(task, stage, kind, best, attempts, limit))
    curriculum_tasks = {r[0] for r in rows}
    tasks = []
    for task in sorted(t for t in catalog if t not in curriculum_tasks):
        needs = [_need(profile, r, device) for r in policy.requirements(task)]
        tasks.append(GatedTask(task, all(n.met for n in needs), needs))

    by_task = {s.task: s for s in steps}
    calib_of = {s.kind: s for s in steps if s.stage == "calibration"}
    nxt, why = "", f"every task is unlocked with {device}"
    locked = [t for t in tasks if not t.unlocked]
    if locked:
        need = next(n for n in locked[0].needs if not n.met)
        calib = calib_of.get(by_task[need.task].kind) if need.task in by_task else None
        if calib is not None and calib.attempts == 0:
            nxt, why = calib.task, f"practise {calib.kind} before {need.task}, which unlocks {locked[0].task}"
        else:
            have = "no score yet" if need.best is None else f"best {need.best:.0f}"
            nxt, why = need.task, f"{locked[0].task} needs {need.task} >= {need.min_score:g} ({have})"
    else:
        untried = [s for s in steps if s.attempts == 0]
        if untried:
            s = untried[0]
            nxt, why = s.task, f"{s.stage}: {s.task} not tried yet with {device}"
    return Progress(device, steps, tasks, nxt, why)
