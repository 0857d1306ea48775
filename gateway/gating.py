"""Task gating: which curriculum scores a user needs, per task and device, before joining it (pure).

A lab writes a policy file (TOML; `COBALT_GATING_FILE`, docs/curriculum.md):

    [tasks.lift]
    requires = [{ task = "eval_pose", min_score = 60 }]          # on the device being used
    [tasks.stack]
    requires = [{ task = "eval_position", min_score = 50, any_device = true }]

`Policy.check` takes the task, the device the user joins with and the user's profile
(protocol/profile.py) and returns None (admitted) or the reason, worded as what to do next. The
session core (gateway/session.py) enforces it; the shell only loads the profile from Redis.
"""

from __future__ import annotations

import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from protocol.profile import Entry

Profile = Mapping[tuple[str, str], Entry]  # (task, device) -> entry


class PolicyError(ValueError):
    """The policy file is malformed (the gateway refuses to start with it)."""


@dataclass(frozen=True)
class Requirement:
    task: str  # a scored (evaluation) task
    min_score: float  # best score needed, 0..100
    any_device: bool = False  # False: the score must be on the device the user joins with


@dataclass(frozen=True)
class Policy:
    rules: Mapping[str, tuple[Requirement, ...]] = field(default_factory=dict)

    def requirements(self, task: str) -> tuple[Requirement, ...]:
        return tuple(self.rules.get(task, ()))

    def check(self, task: str, device: str, profile: Profile) -> str | None:
        """None when every requirement of `task` is met; else what the user should do next."""
        missing = []
        for req in self.requirements(task):
            best, where = _best(profile, req, device)
            if best < req.min_score:
                have = "no attempt yet" if best < 0 else f"your best is {best:.0f}"
                missing.append(f"{req.task} score >= {req.min_score:g} {where} ({have})")
        if not missing:
            return None
        first = self.requirements(task)[0].task if len(missing) == len(self.requirements(task)) else ""
        todo = "; ".join(missing)
        nxt = f"; join {first} first" if first else ""
        return f"task {task!r} needs {todo}{nxt}"[:400]


def _best(profile: Profile, req: Requirement, device: str) -> tuple[float, str]:
    if req.any_device:
        scores = [e.best for (t, _), e in profile.items() if t == req.task and e.attempts]
        return (max(scores) if scores else -1.0), "on any device"
    entry = profile.get((req.task, device))
    return (entry.best if entry is not None and entry.attempts else -1.0), f"with device {device!r}"


def parse_policy(doc: Mapping[str, Any]) -> Policy:
    tasks = doc.get("tasks", {})
    if not isinstance(tasks, Mapping):
        raise PolicyError("'tasks' must be a table of task names")
    rules: dict[str, tuple[Requirement, ...]] = {}
    for name, rule in tasks.items():
        reqs = rule.get("requires", []) if isinstance(rule, Mapping) else None
        if not isinstance(reqs, list):
            raise PolicyError(f"tasks.{name}.requires must be a list of {{task, min_score}} tables")
        out = []
        for r in reqs:
            try:
                req = Requirement(str(r["task"]), float(r["min_score"]), bool(r.get("any_device", False)))
            except (KeyError, TypeError, ValueError) as exc:
                raise PolicyError(f"tasks.{name}.requires: {r!r} needs task and min_score") from exc
            if not 0.0 <= req.min_score <= 100.0:
                raise PolicyError(f"tasks.{name}: min_score {req.min_score} is outside 0..100")
            out.append(req)
        rules[str(name)] = tuple(out)
    return Policy(rules)


def load_policy(path: str | Path | None) -> Policy:
    """The policy in `path` (TOML); no path: an empty policy (nothing gated)."""
    if not path:
        return Policy()
    try:
        with open(path, "rb") as f:
            doc = tomllib.load(f)
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise PolicyError(f"gating policy {path}: {exc}") from exc
    return parse_policy(doc)
