"""Synthetic participants: the attempts and surveys a study would record, with a known effect (pure).

Used to check that the report finds an effect that is there and none that is not (tests), and to
show a lab what a report looks like before running one (`cobalt study simulate`). Each participant
has a skill (lognormal around 1); an evaluation attempt takes `base_time_s / skill` seconds times
lognormal noise, and succeeds with a probability that grows with skill. Between the pre- and
post-test everyone gets `practice` faster (the retest effect); the treatment condition gets
`effect` faster on top. Seeded: the same arguments give the same records.
"""

from __future__ import annotations

import math
import random
from dataclasses import dataclass

from protocol.profile import Attempt
from protocol.study import Assignment, Study, plan
from protocol.survey import TLX_SUBSCALES, SurveyRecord, tlx_scores
from study.demos import DemoRecord


@dataclass(frozen=True)
class Population:
    base_time_s: float = 20.0
    skill_sd: float = 0.25  # of log skill
    noise_sd: float = 0.15  # of log time, per attempt
    practice: float = 0.05  # fraction faster in the post-test, everyone
    effect: float = 0.0  # fraction faster in the post-test, the treatment condition only
    time_limit_s: float = 40.0


def _attempt(task: str, device: str, t: float, time_s: float, limit: float) -> Attempt:
    ok = time_s <= limit
    completion = 1.0 if ok else 0.5
    score = 100 * completion * (0.5 + 0.3 * max(0.0, 1 - time_s / limit) + 0.2 * 0.5)
    return Attempt(
        task, device, "end", t,
        {"score": score, "completion": completion, "time_s": min(time_s, limit), "time_limit_s": limit},
    )  # fmt: skip


def participant(
    study: Study, who: Assignment, pop: Population, seed: int, start_s: float = 1.8e9
) -> tuple[list[Attempt], list[SurveyRecord]]:
    """One participant's attempts (every step of the plan, in order) and questionnaires."""
    rng = random.Random(f"{seed}:{who.participant}")
    skill = math.exp(rng.gauss(0.0, pop.skill_sd))
    treated = who.condition == study.treatment
    t = start_s
    attempts: list[Attempt] = []
    surveys: list[SurveyRecord] = []
    for step in plan(study, who):
        if step.phase == "survey":
            t += 60
            if step.questionnaire == "nasa_tlx":
                ratings = {
                    s: float(min(100, max(0, round(rng.gauss(50 - 10 * treated, 15))))) for s in TLX_SUBSCALES
                }
                raw, score = tlx_scores(ratings)
                surveys.append(
                    SurveyRecord(
                        who.participant,
                        study.name,
                        step.block,
                        step.device,
                        "nasa_tlx",
                        t,
                        ratings=ratings,
                        score=score,
                        raw_tlx=raw,
                    )
                )
            else:
                answers = {k: rng.randint(1, study.likert.scale) for k in study.likert.items}
                mean = sum(answers.values()) / len(answers)
                surveys.append(
                    SurveyRecord(
                        who.participant,
                        study.name,
                        step.block,
                        step.device,
                        "likert",
                        t,
                        answers=answers,
                        scale=study.likert.scale,
                        score=mean,
                    )
                )
            continue
        speedup = 1.0
        if step.phase in ("post", "task"):
            speedup = (1 - pop.practice) * ((1 - pop.effect) if treated else 1.0)
        for _ in range(step.repetitions):
            time_s = pop.base_time_s / skill * speedup * math.exp(rng.gauss(0.0, pop.noise_sd))
            t += time_s + 5
            attempts.append(_attempt(step.task, step.device, t, time_s, pop.time_limit_s))
    return attempts, surveys


def population(
    study: Study, assignments: dict[str, Assignment], pop: Population, seed: int
) -> tuple[dict[str, list[Attempt]], dict[str, list[SurveyRecord]]]:
    attempts, surveys = {}, {}
    for p in study.participants:
        attempts[p], surveys[p] = participant(study, assignments[p], pop, seed)
    return attempts, surveys


def demos(
    study: Study,
    assignments: dict[str, Assignment],
    seed: int,
    device_effect: float = 0.0,
    success_rate: float = 0.85,
    reset_rate: float = 0.1,
) -> list[DemoRecord]:
    """The demos of the study's tasks (lift × 5 without any), until each task has its repetitions
    of successful demos with each device. Each participant has a skill (as above); with every device
    after the study's first one, completion time, path length and jitter are `device_effect` larger
    (0.3: 30 % slower, longer and shakier), the same for everyone: the effect a paired comparison
    should find. An attempt fails with `1 - success_rate`, part of the failures by reset."""
    out: list[DemoRecord] = []
    tasks = study.tasks or (("lift", 5),)
    for p in study.participants:
        rng = random.Random(f"{seed}:demos:{p}")
        skill = math.exp(rng.gauss(0.0, 0.25))
        for device in assignments[p].devices:
            factor = 1.0 + (device_effect if device != study.devices[0] else 0.0)
            for task, reps in tasks:
                ok = 0
                while ok < reps:
                    noise = math.exp(rng.gauss(0.0, 0.15))
                    success = rng.random() < success_rate
                    reason = "end" if success or rng.random() >= reset_rate / (1 - success_rate) else "reset"
                    metrics = {
                        "completion_time_s": 15.0 / skill * factor * noise,
                        "path_length_m": 0.9 / skill * factor * math.exp(rng.gauss(0.0, 0.1)),
                        "jitter_trans_mps2": 3.0 / skill * factor * math.exp(rng.gauss(0.0, 0.1)),
                    }
                    out.append(DemoRecord(p, device, task, success, reason, metrics))
                    ok += success
    return out
