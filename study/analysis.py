"""The study's effect from each participant's attempts and surveys (pure: records in, tables out).

Phases come from the order of attempts, not from a clock or a client's say-so: for each evaluation
task and device, a participant's first `repetitions` attempts are the pre-test and the next
`repetitions` the post-test (the plan, protocol/study.py, puts the training in between; training
tasks are never evaluation tasks). An attempt succeeds when every target was reached in time
(`completion` = 1); its time is `time_s` (docs/curriculum.md).

Per participant and device: pre/post success rate, mean time and mean score. Per participant
(averaged over devices): the improvement, pre minus post time and post minus pre success. The
tests (study/stats.py) ask, one-sided, whether the treatment condition improved more than the
control, and whether its post-test was faster.
"""

from __future__ import annotations

import math
from collections import defaultdict
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from protocol.profile import Attempt
from protocol.study import Assignment, Study
from protocol.survey import SurveyRecord
from study.stats import TestResult, greater


@dataclass(frozen=True)
class DeviceResult:
    """One participant's pre- and post-test with one device (NaN where a phase has no attempt)."""

    participant: str
    condition: str
    device: str
    pre_n: int
    post_n: int
    pre_success: float
    post_success: float
    pre_time_s: float
    post_time_s: float
    pre_score: float
    post_score: float

    @property
    def complete(self) -> bool:
        return self.pre_n > 0 and self.post_n > 0


@dataclass(frozen=True)
class Summary:
    """One condition x device x phase over its participants."""

    condition: str
    device: str
    phase: str
    participants: int
    success: float
    time_s: float
    time_sd: float
    score: float


@dataclass
class Analysis:
    study: str
    treatment: str
    control: str
    results: list[DeviceResult]
    summary: list[Summary]
    tests: dict[str, TestResult]
    improvement: dict[str, dict[str, float]]  # participant -> time_gain_s, success_gain (over devices)
    tlx: dict[tuple[str, str], list[float]] = field(default_factory=dict)  # (condition, device) -> scores
    likert: dict[tuple[str, str], list[float]] = field(default_factory=dict)
    missing: list[str] = field(default_factory=list)  # participants without a complete pre+post test


def split_phases(study: Study, attempts: Sequence[Attempt]) -> dict[tuple[str, str, str], list[Attempt]]:
    """(phase, task, device) -> attempts, phase "pre" or "post", by order per evaluation task and device."""
    by_pair: dict[tuple[str, str], list[Attempt]] = defaultdict(list)
    for a in sorted(attempts, key=lambda a: a.t):
        if a.task in study.eval_tasks:
            by_pair[(a.task, a.device)].append(a)
    out: dict[tuple[str, str, str], list[Attempt]] = {}
    n = study.repetitions
    for (task, device), seq in by_pair.items():
        out[("pre", task, device)] = seq[:n]
        out[("post", task, device)] = seq[n : 2 * n]
    return out


def succeeded(a: Attempt) -> bool:
    return a.metrics.get("completion", 0.0) >= 1.0 - 1e-9


def _mean(values: Sequence[float]) -> float:
    return float(np.mean(values)) if len(values) else math.nan


def device_results(study: Study, who: Assignment, attempts: Sequence[Attempt]) -> list[DeviceResult]:
    phases = split_phases(study, attempts)
    out = []
    for device in who.devices:
        pre, post = (
            [a for t in study.eval_tasks for a in phases.get((ph, t, device), [])] for ph in ("pre", "post")
        )
        out.append(
            DeviceResult(
                who.participant,
                who.condition,
                device,
                len(pre),
                len(post),
                _mean([float(succeeded(a)) for a in pre]),
                _mean([float(succeeded(a)) for a in post]),
                _mean([a.metrics.get("time_s", math.nan) for a in pre]),
                _mean([a.metrics.get("time_s", math.nan) for a in post]),
                _mean([a.metrics.get("score", math.nan) for a in pre]),
                _mean([a.metrics.get("score", math.nan) for a in post]),
            )
        )
    return out


def analyse(
    study: Study,
    assignments: Mapping[str, Assignment],
    attempts: Mapping[str, Sequence[Attempt]],
    surveys: Mapping[str, Sequence[SurveyRecord]] | None = None,
    seed: int = 0,
    use_scipy: bool = True,
) -> Analysis:
    results: list[DeviceResult] = []
    missing = []
    improvement: dict[str, dict[str, float]] = {}
    for p in study.participants:
        who = assignments[p]
        rows = device_results(study, who, attempts.get(p, ()))
        results += rows
        done = [r for r in rows if r.complete]
        if not done:
            missing.append(p)
            continue
        improvement[p] = {
            "time_gain_s": _mean([r.pre_time_s - r.post_time_s for r in done]),
            "success_gain": _mean([r.post_success - r.pre_success for r in done]),
            "post_time_s": _mean([r.post_time_s for r in done]),
        }

    summary = []
    for cond in study.conditions:
        for device in study.devices:
            rows = [r for r in results if r.condition == cond.name and r.device == device and r.complete]
            for ph in ("pre", "post"):
                times = [getattr(r, f"{ph}_time_s") for r in rows]
                summary.append(
                    Summary(
                        cond.name,
                        device,
                        ph,
                        len(rows),
                        _mean([getattr(r, f"{ph}_success") for r in rows]),
                        _mean(times),
                        float(np.std(times, ddof=1)) if len(times) > 1 else math.nan,
                        _mean([getattr(r, f"{ph}_score") for r in rows]),
                    )
                )

    def group(cond: str, key: str) -> list[float]:
        return [v[key] for p, v in improvement.items() if assignments[p].condition == cond]

    tr, ct = study.treatment, study.control
    tests = {
        # the treatment got faster by more seconds than the control did
        "time_improvement": greater(group(tr, "time_gain_s"), group(ct, "time_gain_s"), seed, use_scipy),
        # its success rate rose by more
        "success_improvement": greater(group(tr, "success_gain"), group(ct, "success_gain"), seed, use_scipy),
        # its post-test was faster (the control's post-test time is greater)
        "post_time": greater(group(ct, "post_time_s"), group(tr, "post_time_s"), seed, use_scipy),
    }

    tlx: dict[tuple[str, str], list[float]] = defaultdict(list)
    likert: dict[tuple[str, str], list[float]] = defaultdict(list)
    for p, records in (surveys or {}).items():
        if p not in assignments:
            continue
        # one answer per questionnaire and block: a client that resent (no confirmation seen) counts once
        mine = sorted((r for r in records if r.study == study.name), key=lambda r: r.t)
        latest = {(r.block, r.device, r.kind): r for r in mine}
        for r in latest.values():
            target = tlx if r.kind == "nasa_tlx" else likert
            target[(assignments[p].condition, r.device)].append(r.score)
    return Analysis(
        study.name, tr, ct, results, summary, tests, improvement, dict(tlx), dict(likert), missing
    )
