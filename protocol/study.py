"""A user study's definition, who is in which condition, and each participant's plan (pure).

A lab writes the study in TOML (docs/study.md). `parse_study` validates it (`StudyError` names the
field); `assign` deals the listed participants to the conditions, balanced and reproducibly from the
seed, each with the devices in a counterbalanced order; `plan` is what one participant does, block
by block (one block per device): the pre-test (the evaluation tasks), the condition's training,
the post-test (the same evaluation tasks again), the study's tasks, then the questionnaires. The
gateway sends the plan to an enrolled participant after `welcome`; `cobalt study report` reads the
same definition to split each participant's attempts into pre- and post-test.
"""

from __future__ import annotations

import itertools
import random
import tomllib
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import msgspec

from protocol.messages import DEVICES, valid_name
from protocol.survey import LIKERT_SCALES, LikertForm


class StudyError(ValueError):
    """The study file is malformed (the gateway refuses to start with it; the report says why)."""


class Condition(msgspec.Struct, frozen=True):
    name: str
    training: tuple[str, ...] = ()  # curriculum tasks done between pre- and post-test, in order
    training_repetitions: int = 1


class Assignment(msgspec.Struct, frozen=True):
    participant: str
    condition: str
    devices: tuple[str, ...]  # in the order the participant uses them


class Step(msgspec.Struct, frozen=True, omit_defaults=True):
    """One thing to do: `repetitions` attempts of `task` with `device`, or a questionnaire."""

    block: str  # "b1", "b2", ...: one per device
    phase: str  # pre | training | post | task | survey
    device: str
    task: str = ""
    repetitions: int = 0
    questionnaire: str = ""  # nasa_tlx | likert (phase survey)


class Study(msgspec.Struct, frozen=True):
    name: str
    seed: int
    participants: tuple[str, ...]
    devices: tuple[str, ...]
    conditions: tuple[Condition, ...]
    eval_tasks: tuple[str, ...]  # the pre/post test
    repetitions: int  # attempts per evaluation task in the pre-test, and again in the post-test
    tasks: tuple[tuple[str, int], ...] = ()  # (task, repetitions) after the post-test
    treatment: str = ""  # the condition expected to improve more (the report's one-sided test)
    control: str = ""
    consent: str = ""
    likert: LikertForm = LikertForm()
    tlx_pairs: bool = False  # ask the 15 pairwise comparisons (weighted TLX)

    def condition(self, name: str) -> Condition:
        return next(c for c in self.conditions if c.name == name)


def _names(value: Any, what: str, allow_empty: bool = False) -> tuple[str, ...]:
    if not isinstance(value, list) or not all(isinstance(v, str) and valid_name(v) for v in value):
        raise StudyError(f"{what} must be a list of names (lower case, digits, _ and -, up to 32)")
    if not value and not allow_empty:
        raise StudyError(f"{what} must not be empty")
    if len(set(value)) != len(value):
        raise StudyError(f"{what} lists a name twice")
    return tuple(value)


def _positive(value: Any, what: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise StudyError(f"{what} must be a positive integer, not {value!r}")
    return value


def parse_study(doc: Mapping[str, Any]) -> Study:
    s = doc.get("study")
    if not isinstance(s, Mapping):
        raise StudyError("the file needs a [study] table")
    name = s.get("name")
    if not isinstance(name, str) or not valid_name(name):
        raise StudyError("study.name must be a name (lower case, digits, _ and -, up to 32)")
    seed = s.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int):
        raise StudyError("study.seed must be an integer")
    participants = _names(s.get("participants"), "study.participants")
    devices = _names(s.get("devices"), "study.devices")
    unknown = [d for d in devices if d not in DEVICES]
    if unknown:
        raise StudyError(f"study.devices: unknown {', '.join(unknown)}; devices are {', '.join(DEVICES)}")
    eval_tasks = _names(s.get("eval_tasks"), "study.eval_tasks")
    repetitions = _positive(s.get("repetitions", 1), "study.repetitions")
    tasks = []
    for t in s.get("tasks", []):
        if not isinstance(t, Mapping) or not isinstance(t.get("task"), str) or not valid_name(t["task"]):
            raise StudyError(f'study.tasks: {t!r} needs task = "<name>" (and repetitions)')
        tasks.append((t["task"], _positive(t.get("repetitions", 1), f"study.tasks.{t['task']}.repetitions")))

    conds = doc.get("conditions")
    if not isinstance(conds, Mapping) or len(conds) < 2:
        raise StudyError("the file needs at least two [conditions.<name>] tables (e.g. curriculum, control)")
    conditions = []
    for cname, c in conds.items():
        if not valid_name(cname) or not isinstance(c, Mapping):
            raise StudyError(f"conditions.{cname}: not a valid condition name or table")
        training = _names(c.get("training", []), f"conditions.{cname}.training", allow_empty=True)
        reps = _positive(c.get("training_repetitions", 1), f"conditions.{cname}.training_repetitions")
        overlap = sorted(set(training) & set(eval_tasks))
        if overlap:
            raise StudyError(
                f"conditions.{cname}.training: {', '.join(overlap)} is also a pre/post test task "
                "(training attempts would be counted as tests)"
            )
        conditions.append(Condition(cname, training, reps))
    names = [c.name for c in conditions]

    treatment, control = s.get("treatment", ""), s.get("control", "")
    if not treatment and not control and len(conditions) == 2:
        trained = [c.name for c in conditions if c.training]
        if len(trained) == 1:  # the obvious reading: the trained condition against the untrained one
            treatment, control = trained[0], next(n for n in names if n != trained[0])
    if treatment not in names or control not in names or treatment == control:
        raise StudyError(
            f"study.treatment and study.control must name two different conditions of {', '.join(names)}"
        )

    lk = doc.get("likert", {})
    if not isinstance(lk, Mapping):
        raise StudyError("[likert] must be a table")
    scale = lk.get("scale", 7)
    if scale not in LIKERT_SCALES:
        raise StudyError(f"likert.scale must be one of {LIKERT_SCALES}, not {scale!r}")
    items = lk.get("items", {})
    if not isinstance(items, Mapping) or not all(
        valid_name(k) and isinstance(v, str) and v for k, v in items.items()
    ):
        raise StudyError('likert.items must be a table of id = "statement" (ids are names)')
    consent = s.get("consent", "")
    if not isinstance(consent, str):
        raise StudyError("study.consent must be a string")
    return Study(
        name=name,
        seed=seed,
        participants=participants,
        devices=devices,
        conditions=tuple(conditions),
        eval_tasks=eval_tasks,
        repetitions=repetitions,
        tasks=tuple(tasks),
        treatment=treatment,
        control=control,
        consent=consent,
        likert=LikertForm(scale=scale, items=dict(items)),
        tlx_pairs=bool(s.get("tlx_pairs", False)),
    )


def load_study(path: str | Path | None) -> Study | None:
    """The study in `path` (TOML); no path: None (no study mode)."""
    if not path:
        return None
    try:
        with open(path, "rb") as f:
            doc = tomllib.load(f)
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise StudyError(f"study {path}: {exc}") from exc
    return parse_study(doc)


def assign(study: Study) -> dict[str, Assignment]:
    """participant -> assignment. The participants are shuffled with the study's seed and dealt to
    the conditions in turn (group sizes differ by at most one); within a condition, members take the
    device orders in turn (every order equally often, up to one), so device order is counterbalanced.
    The same file always gives the same assignment."""
    rng = random.Random(f"{study.name}:{study.seed}")
    order = list(study.participants)
    rng.shuffle(order)
    orders = list(itertools.permutations(study.devices))
    start = rng.randrange(len(orders))
    seen: dict[str, int] = {}
    out = {}
    for i, p in enumerate(order):
        cond = study.conditions[i % len(study.conditions)].name
        k = seen.get(cond, 0)
        seen[cond] = k + 1
        out[p] = Assignment(p, cond, orders[(start + k) % len(orders)])
    return out


def plan(study: Study, assignment: Assignment) -> list[Step]:
    """What the participant does, in order: per device a block of pre-test, training, post-test,
    the study's tasks and the questionnaires."""
    cond = study.condition(assignment.condition)
    steps: list[Step] = []
    for b, device in enumerate(assignment.devices, start=1):
        block = f"b{b}"
        steps += [Step(block, "pre", device, t, study.repetitions) for t in study.eval_tasks]
        steps += [Step(block, "training", device, t, cond.training_repetitions) for t in cond.training]
        steps += [Step(block, "post", device, t, study.repetitions) for t in study.eval_tasks]
        steps += [Step(block, "task", device, t, n) for t, n in study.tasks]
        steps.append(Step(block, "survey", device, questionnaire="nasa_tlx"))
        if study.likert.items:
            steps.append(Step(block, "survey", device, questionnaire="likert"))
    return steps
