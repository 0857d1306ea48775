"""The study's recorded demos per device and group, and the devices compared within participants (pure).

The demos are the dataset's (robomimic attributes: operator, device, task, success, end_reason and
the `metric_*` of docs/metrics.md); the shell (cobalt/study.py) reads them into `DemoRecord`s. Only
the study's participants and tasks count, and never a discarded episode. Per participant, device and
task: demos, success rate (the operator's verdict when given, else the simulator's check), mean
completion time of the successful demos, resets (demos the operator ended with reset), mean path
length and mean translational jitter. Per task, device and condition: their means over participants.

The device comparison is paired: for each task and metric, every participant who has a value with
both devices contributes the pair (the first device of the study against each other one), so a
participant's skill cancels out; the NASA-TLX and Likert scores per device are compared the same way.
The test is two-sided (study/stats.py `paired`): a device may be better or worse.
"""

from __future__ import annotations

import math
from collections import defaultdict
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from protocol.study import Assignment, Study
from protocol.survey import SurveyRecord
from study.stats import TestResult, paired

NEVER_COUNTED = frozenset({"discard"})  # a discarded episode is no demo (older files may hold some)
METRICS = ("success", "completion_time_s", "resets", "path_length_m", "jitter_trans_mps2")
LABELS = {
    "success": "success rate",
    "completion_time_s": "completion time (s)",
    "resets": "resets",
    "path_length_m": "path length (m)",
    "jitter_trans_mps2": "jitter (m/s²)",
    "nasa_tlx": "NASA-TLX",
    "likert": "Likert (mean answer)",
}
SURVEY_TASK = "questionnaire"  # the task column of the questionnaires' device comparison


@dataclass(frozen=True)
class DemoRecord:
    participant: str  # the demo's `operator`
    device: str
    task: str
    success: bool
    end_reason: str = "end"
    metrics: Mapping[str, float] = field(default_factory=dict)


@dataclass(frozen=True)
class DemoCell:
    """One participant's demos of one task with one device (NaN where nothing measured it)."""

    participant: str
    condition: str
    device: str
    task: str
    demos: int
    success: float
    completion_time_s: float
    resets: float
    path_length_m: float
    jitter_trans_mps2: float


@dataclass(frozen=True)
class DeviceSummary:
    task: str
    device: str
    condition: str
    participants: int
    means: dict[str, float]
    sds: dict[str, float]


@dataclass(frozen=True)
class DeviceTest:
    task: str
    metric: str
    device_a: str
    device_b: str
    result: TestResult  # mean_a - mean_b over the participants with both devices


@dataclass
class DemoAnalysis:
    study: str
    devices: tuple[str, ...]
    cells: list[DemoCell]
    summary: list[DeviceSummary]
    tests: list[DeviceTest]
    surveys: dict[tuple[str, str, str], float]  # (participant, device, kind) -> score (latest per block)


def _mean(values: Sequence[float]) -> float:
    finite = [v for v in values if math.isfinite(v)]
    return float(np.mean(finite)) if finite else math.nan


def _sd(values: Sequence[float]) -> float:
    finite = [v for v in values if math.isfinite(v)]
    return float(np.std(finite, ddof=1)) if len(finite) > 1 else math.nan


def study_tasks(study: Study) -> tuple[str, ...]:
    """The study's own tasks; without any, every task its participants recorded counts."""
    return tuple(t for t, _ in study.tasks)


def cells(study: Study, assignments: Mapping[str, Assignment], demos: Sequence[DemoRecord]) -> list[DemoCell]:
    tasks = set(study_tasks(study))
    groups: dict[tuple[str, str, str], list[DemoRecord]] = defaultdict(list)
    for d in demos:
        if d.participant not in assignments or d.end_reason in NEVER_COUNTED:
            continue
        if (tasks and d.task not in tasks) or d.device not in study.devices:
            continue
        groups[(d.participant, d.device, d.task)].append(d)
    out = []
    for (p, device, task), ds in sorted(groups.items()):
        ok = [d for d in ds if d.success]
        out.append(
            DemoCell(
                p, assignments[p].condition, device, task, len(ds),
                sum(d.success for d in ds) / len(ds),
                _mean([d.metrics.get("completion_time_s", math.nan) for d in ok]),
                float(sum(d.end_reason == "reset" for d in ds)),
                _mean([d.metrics.get("path_length_m", math.nan) for d in ds]),
                _mean([d.metrics.get("jitter_trans_mps2", math.nan) for d in ds]),
            )
        )  # fmt: skip
    return out


def survey_scores(
    study: Study, assignments: Mapping[str, Assignment], surveys: Mapping[str, Sequence[SurveyRecord]]
) -> dict[tuple[str, str, str], float]:
    """(participant, device, kind) -> the mean score of that device's questionnaires (each block's latest)."""
    scores: dict[tuple[str, str, str], list[float]] = defaultdict(list)
    for p, records in surveys.items():
        if p not in assignments:
            continue
        mine = sorted((r for r in records if r.study == study.name), key=lambda r: r.t)
        latest = {(r.block, r.device, r.kind): r for r in mine}
        for r in latest.values():
            scores[(p, r.device, r.kind)].append(r.score)
    return {k: float(np.mean(v)) for k, v in scores.items()}


def analyse_demos(
    study: Study,
    assignments: Mapping[str, Assignment],
    demos: Sequence[DemoRecord],
    surveys: Mapping[str, Sequence[SurveyRecord]] | None = None,
    seed: int = 0,
    use_scipy: bool = True,
) -> DemoAnalysis:
    rows = cells(study, assignments, demos)
    summary = []
    for task in sorted({c.task for c in rows}):
        for device in study.devices:
            for cond in study.conditions:
                mine = [c for c in rows if c.task == task and c.device == device and c.condition == cond.name]
                if not mine:
                    continue
                summary.append(
                    DeviceSummary(
                        task, device, cond.name, len(mine),
                        {m: _mean([getattr(c, m) for c in mine]) for m in METRICS},
                        {m: _sd([getattr(c, m) for c in mine]) for m in METRICS},
                    )
                )  # fmt: skip
    scores = survey_scores(study, assignments, surveys or {})
    tests = []
    first, others = study.devices[0], study.devices[1:]
    for other in others:
        for task in sorted({c.task for c in rows}):
            by = {(c.participant, c.device): c for c in rows if c.task == task}
            for metric in METRICS:
                pairs = [
                    (getattr(by[(p, first)], metric), getattr(by[(p, other)], metric))
                    for p in study.participants
                    if (p, first) in by and (p, other) in by
                ]
                pairs = [(x, y) for x, y in pairs if math.isfinite(x) and math.isfinite(y)]
                a, b = [x for x, _ in pairs], [y for _, y in pairs]
                tests.append(DeviceTest(task, metric, first, other, paired(a, b, seed, use_scipy)))
        for kind in ("nasa_tlx", "likert"):
            both = [p for p in study.participants if {(p, first, kind), (p, other, kind)} <= scores.keys()]
            if both:
                a = [scores[(p, first, kind)] for p in both]
                b = [scores[(p, other, kind)] for p in both]
                tests.append(DeviceTest(SURVEY_TASK, kind, first, other, paired(a, b, seed, use_scipy)))
    return DemoAnalysis(study.name, study.devices, rows, summary, tests, scores)
