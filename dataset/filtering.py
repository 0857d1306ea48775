"""Quality filters over demos, written as robomimic `mask/<key>` lists (demo data is never touched).

Rules are small frozen dataclasses evaluated against `DemoInfo` rows (attributes and `metric_*`),
so the selection is a pure function and the only I/O is reading attributes and writing one mask.
A rule never passes a NaN (unmeasured) value. Text form, for the CLI (`parse_rule`):

    success                      success attribute is true
    not_interrupted              drop crash-recovered demos
    path_length_m<=p50           metric at or below its 50th percentile over the candidate demos
    jitter_trans_mps2<=3.5       absolute threshold (also >=)
    operator==alice              attribute equality (also !=); numbers compare as numbers,
                                 so `success==1` and `success==1.0` are the same rule
    end_reason!=reset            drop the demos an operator abandoned with reset

Several rules are ANDed (each narrows what the previous ones passed). A rule that does not parse,
or that names neither an attribute nor a metric of the demos, is a `RuleError` whose message lists
the valid names (`check_rules`).
"""

from __future__ import annotations

import math
import os
import re
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np

from dataset.robomimic import DemoInfo, read_demo_infos, read_mask, write_mask


def _num(v: object) -> float:
    try:
        return float(v)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        return math.nan


def _cmp(x: float, op: str, thr: float) -> bool:
    if math.isnan(x):
        return False
    return x <= thr if op == "<=" else x >= thr


@dataclass(frozen=True)
class Threshold:
    """metric (or numeric attribute) `op` value, op in {"<=", ">="}."""

    key: str
    op: str
    value: float

    def __post_init__(self) -> None:
        if self.op not in ("<=", ">="):
            raise ValueError(f"op must be <= or >=, got {self.op!r}")

    def select(self, demos: Sequence[DemoInfo]) -> list[bool]:
        return [_cmp(_num(d.get(self.key)), self.op, self.value) for d in demos]


@dataclass(frozen=True)
class Percentile:
    """metric `op` its q-th percentile over the demos given (numpy 'linear', NaNs ignored).
    `Percentile("path_length_m", 50)` keeps demos within the 50th percentile of path length."""

    key: str
    q: float
    op: str = "<="

    def select(self, demos: Sequence[DemoInfo]) -> list[bool]:
        vals = np.array([_num(d.get(self.key)) for d in demos], dtype=float)
        finite = vals[np.isfinite(vals)]
        if len(finite) == 0:
            return [False] * len(demos)
        thr = float(np.percentile(finite, self.q))
        return [_cmp(v, self.op, thr) for v in vals]


@dataclass(frozen=True)
class Equals:
    """attribute == value (or != with negate), compared as strings: operator, device, task, region."""

    key: str
    value: str
    negate: bool = False

    def select(self, demos: Sequence[DemoInfo]) -> list[bool]:
        return [_equal(d.get(self.key, ""), self.value) != self.negate for d in demos]


def _equal(attr: object, value: str) -> bool:
    """Numbers as numbers (1 == 1.0 == True), everything else as text."""
    a, v = _num(attr), _num(value)
    if not math.isnan(a) and not math.isnan(v):
        return a == v
    if isinstance(attr, bytes):
        attr = attr.decode("utf-8", "replace")
    return str(attr) == value


class RuleError(ValueError):
    """A filter rule that does not parse or names nothing the demos have; the message says what would."""


@dataclass(frozen=True)
class Flag:
    """boolean attribute is `value`: Flag("success") = success only, Flag("interrupted", False)."""

    key: str
    value: bool = True

    def select(self, demos: Sequence[DemoInfo]) -> list[bool]:
        return [bool(d.get(self.key, False)) == self.value for d in demos]


def SuccessOnly() -> Flag:
    return Flag("success", True)


Rule = Threshold | Percentile | Equals | Flag

_RULE_RE = re.compile(r"^\s*([A-Za-z_][\w.]*)\s*(<=|>=|==|!=)\s*(.+?)\s*$")


def parse_rule(text: str) -> Rule:
    """Parse one rule in the text form of the module docstring."""
    t = text.strip()
    if t == "success":
        return Flag("success", True)
    if t == "not_interrupted":
        return Flag("interrupted", False)
    m = _RULE_RE.match(t)
    if not m:
        raise RuleError(
            f"cannot parse filter rule {text!r}: expected success, not_interrupted or NAME OP VALUE "
            "with OP one of <= >= == != (e.g. path_length_m<=p50, operator==ada)"
        )
    key, op, val = m.groups()
    if op in ("==", "!="):
        return Equals(key, val, negate=op == "!=")
    pm = re.fullmatch(r"p(\d+(?:\.\d+)?)", val)
    if pm:
        return Percentile(key, float(pm.group(1)), op)
    threshold = _num(val)
    if math.isnan(threshold):
        raise RuleError(f"filter rule {text!r}: {val!r} is neither a number nor a percentile like p50")
    return Threshold(key, op, threshold)


def rule_names(demos: Sequence[DemoInfo]) -> list[str]:
    """Every name a rule may use over these demos: attributes, and metrics by their bare name."""
    names = {"success", "not_interrupted"}
    for d in demos:
        names.update(k for k in d.attrs if k not in ("model_file",))
        names.update(d.metrics)
    return sorted(names)


def check_rules(rules: Sequence[Rule], demos: Sequence[DemoInfo]) -> None:
    """Refuse a rule naming something no demo has (a typo would otherwise select nothing silently)."""
    if not demos:
        return
    valid = set(rule_names(demos))
    for rule in rules:
        if rule.key not in valid and not (isinstance(rule, Flag) and rule.key == "interrupted"):
            raise RuleError(
                f"no attribute or metric {rule.key!r} in these demos; valid: {', '.join(sorted(valid))}"
            )


def select_demos(demos: Sequence[DemoInfo], rules: Iterable[Rule]) -> list[str]:
    """Names of the demos passing every rule, in order. Rules apply in sequence, each to the demos
    that passed the previous ones (so a percentile is taken among, e.g., successful demos only)."""
    cur = list(demos)
    for rule in rules:
        keep = rule.select(cur)
        cur = [d for d, k in zip(cur, keep, strict=True) if k]
    return [d.name for d in cur]


def apply_filter(
    path: str | os.PathLike[str],
    key: str,
    rules: Iterable[Rule | str],
    base_mask: str | None = None,
    progress: bool | None = False,
) -> list[str]:
    """Select demos of the file (or of `mask/<base_mask>`) with `rules` and write `mask/<key>`."""
    parsed = [parse_rule(r) if isinstance(r, str) else r for r in rules]
    demos = read_demo_infos(path, progress)
    if base_mask is not None:
        allowed = set(read_mask(path, base_mask))
        demos = [d for d in demos if d.name in allowed]
    check_rules(parsed, demos)
    names = select_demos(demos, parsed)
    write_mask(path, key, names)
    return names


def train_valid_split(
    names: Sequence[str], valid_fraction: float = 0.1, seed: int = 0
) -> tuple[list[str], list[str]]:
    """robomimic-style random split of demo names into (train, valid) for `mask/train`, `mask/valid`."""
    rng = np.random.default_rng(seed)
    idx = rng.permutation(len(names))
    n_valid = round(len(names) * valid_fraction)
    chosen = set(idx[:n_valid].tolist())
    valid = [n for i, n in enumerate(names) if i in chosen]
    train = [n for i, n in enumerate(names) if i not in chosen]
    return train, valid
