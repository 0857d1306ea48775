"""Operator profiles: curriculum scores per (task, device), the proficiency that gating reads.

Stored as one Redis hash per user (`protocol.keys.user_profile`), one field per "task|device" holding
a JSON `Entry`. Workers write it when a scored (curriculum) episode ends; the gateway reads it when
a user joins a gated task. The merge of a new attempt into an entry (`record_attempt`) is pure; the
writers run it under WATCH/MULTI so two workers finishing at once lose neither attempt.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import msgspec

SEP = "|"


class Entry(msgspec.Struct, frozen=True):
    """A user's record on one curriculum task with one device."""

    best: float = 0.0  # best score (0..100) over completed attempts
    last: float = 0.0
    attempts: int = 0  # scored episodes that ended (any reason)
    resets: int = 0  # of those, ended by the operator's reset (a restart)
    updated: float = 0.0  # s since the epoch of the last attempt
    metrics: dict[str, float] = {}  # the last attempt's metrics (accuracy, precision, time, ...)


def field(task: str, device: str) -> str:
    if SEP in task or SEP in device:
        raise ValueError(f"task and device names must not contain {SEP!r}")
    return f"{task}{SEP}{device}"


def split_field(name: str) -> tuple[str, str]:
    task, _, device = name.partition(SEP)
    return task, device


# Episode ends that are not the operator's own verdict on the attempt (docs/protocol.md end reasons).
ABANDONED = frozenset({"leave", "preempted", "worker_reaped", "shutdown"})


def counts_as_attempt(metrics: Mapping[str, float], reason: str, kept: bool = True) -> bool:
    """Whether an ended scored episode is an attempt. Not when it became no demo (discarded by the
    operator, or idle: dataset/keep.py), nor when it was left (or cut off) before any target was
    reached — the episode a worker opens after `end` that the user then leaves, or a lost worker,
    measure nothing about the operator. Attempts are exactly the scored demos."""
    if not kept:
        return False
    return not (reason in ABANDONED and not float(metrics.get("targets_reached", 0.0) or 0.0) > 0)


def record_attempt(entry: Entry | None, metrics: Mapping[str, float], reason: str, now_s: float) -> Entry:
    """`entry` with one more attempt. A reset counts as an attempt and a reset but never raises `best`
    (a restarted attempt is not a result); any other end counts its score."""
    old = entry or Entry()
    score = float(metrics.get("score", 0.0))
    score = score if math.isfinite(score) else 0.0
    is_reset = reason == "reset"
    clean = {k: float(v) for k, v in metrics.items() if isinstance(v, int | float) and math.isfinite(v)}
    return Entry(
        best=old.best if is_reset else max(old.best, score),
        last=score,
        attempts=old.attempts + 1,
        resets=old.resets + int(is_reset),
        updated=now_s,
        metrics=clean,
    )


class Attempt(msgspec.Struct, frozen=True):
    """One scored attempt as the history keeps it (`protocol.keys.user_attempts`, oldest first)."""

    task: str
    device: str
    reason: str  # how the episode ended (docs/protocol.md end reasons)
    t: float  # s since the epoch, when it ended
    metrics: dict[str, float] = {}


def attempt(task: str, device: str, metrics: Mapping[str, float], reason: str, now_s: float) -> Attempt:
    clean = {k: float(v) for k, v in metrics.items() if isinstance(v, int | float) and math.isfinite(v)}
    return Attempt(task, device, reason, now_s, clean)


_encoder = msgspec.json.Encoder()
_decoder = msgspec.json.Decoder(Entry)
_attempt_decoder = msgspec.json.Decoder(Attempt)


def encode_attempt(a: Attempt) -> bytes:
    return _encoder.encode(a)


def decode_attempts(raw: list[bytes] | list[str]) -> list[Attempt]:
    """An attempts list as read from Redis (unreadable entries are skipped)."""
    out = []
    for item in raw:
        try:
            out.append(_attempt_decoder.decode(item))
        except msgspec.DecodeError:
            continue
    return out


def encode(entry: Entry) -> bytes:
    return _encoder.encode(entry)


def decode(raw: bytes | str) -> Entry:
    return _decoder.decode(raw)


def decode_profile(raw: Mapping[bytes | str, bytes | str]) -> dict[tuple[str, str], Entry]:
    """A profile hash as read from Redis: (task, device) -> entry (unreadable fields are skipped)."""
    out: dict[tuple[str, str], Entry] = {}
    for k, v in raw.items():
        name = k.decode() if isinstance(k, bytes) else k
        try:
            out[split_field(name)] = decode(v)
        except msgspec.DecodeError:
            continue
    return out
