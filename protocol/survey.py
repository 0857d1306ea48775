"""Questionnaires of the user study: NASA-TLX and Likert, their answers, validation and scoring (pure).

A participant answers them in the client after a block of tasks with one device (docs/study.md).
The answers arrive as a `survey` message (protocol/messages.py); `validate` checks them against the
questionnaire the study defines and returns the stored `SurveyRecord`, or raises `SurveyError` with
a reason the client can show next to the field. The gateway appends the record to the user's
surveys list in Redis (`protocol.keys.user_surveys`), beside the profile; `cobalt study report`
reads it back.

NASA-TLX (Hart & Staveland 1988): six subscales rated 0..100. Raw TLX is their mean. The weighted
TLX uses the 15 pairwise comparisons ("which contributed more to the workload?"): each subscale's
weight is how often it was chosen (0..5, summing to 15), and the score is sum(weight x rating) / 15.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Mapping, Sequence

import msgspec

TLX_SUBSCALES = ("mental", "physical", "temporal", "performance", "effort", "frustration")
TLX_PAIRS: tuple[tuple[str, str], ...] = tuple(itertools.combinations(TLX_SUBSCALES, 2))  # the 15 pairs
LIKERT_SCALES = (5, 7)
KINDS = ("nasa_tlx", "likert")


class SurveyError(ValueError):
    """The answers do not fit the questionnaire; the reason says which field and why."""


class LikertForm(msgspec.Struct, frozen=True):
    """A Likert questionnaire: item id -> statement, answered 1 (strongly disagree) .. scale."""

    scale: int = 7
    items: dict[str, str] = {}


class SurveyRecord(msgspec.Struct, frozen=True, omit_defaults=True):
    """One answered questionnaire as stored (JSON, one list entry in Redis)."""

    user: str
    study: str
    block: str  # which block of tasks it follows (the study's plan names them)
    device: str
    kind: str  # nasa_tlx | likert
    t: float  # s since the epoch, the gateway's receive time
    ratings: dict[str, float] = {}  # nasa_tlx: subscale -> 0..100
    pairs: list[str] = []  # nasa_tlx, optional: the chosen subscale of each of TLX_PAIRS, in order
    answers: dict[str, int] = {}  # likert: item -> 1..scale
    scale: int = 0  # likert: the scale answered on
    score: float = 0.0  # nasa_tlx: weighted TLX if pairs were given, else raw TLX; likert: mean answer
    raw_tlx: float = 0.0  # nasa_tlx: the unweighted mean


def tlx_weights(pairs: Sequence[str]) -> dict[str, int]:
    """Each subscale's weight: how often it was chosen in the 15 comparisons (validated)."""
    if len(pairs) != len(TLX_PAIRS):
        raise SurveyError(f"pairs: {len(pairs)} choices given, the 15 pairwise comparisons need 15")
    weights = dict.fromkeys(TLX_SUBSCALES, 0)
    for i, (choice, pair) in enumerate(zip(pairs, TLX_PAIRS, strict=True)):
        if choice not in pair:
            raise SurveyError(f"pairs[{i}]: {choice!r} is not one of the pair {pair[0]!r} / {pair[1]!r}")
        weights[choice] += 1
    return weights


def tlx_scores(ratings: Mapping[str, float], pairs: Sequence[str] = ()) -> tuple[float, float]:
    """(raw TLX, weighted TLX or raw when no pairs) of validated ratings."""
    raw = sum(ratings[s] for s in TLX_SUBSCALES) / len(TLX_SUBSCALES)
    if not pairs:
        return raw, raw
    weights = tlx_weights(pairs)
    return raw, sum(weights[s] * ratings[s] for s in TLX_SUBSCALES) / len(TLX_PAIRS)


def _check_ratings(ratings: Mapping[str, float]) -> dict[str, float]:
    missing = [s for s in TLX_SUBSCALES if s not in ratings]
    extra = sorted(set(ratings) - set(TLX_SUBSCALES))
    if missing or extra:
        raise SurveyError(
            f"ratings: NASA-TLX needs exactly {', '.join(TLX_SUBSCALES)}"
            + (f"; missing {', '.join(missing)}" if missing else "")
            + (f"; unknown {', '.join(extra)}" if extra else "")
        )
    out = {}
    for s in TLX_SUBSCALES:
        v = ratings[s]
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v) or not 0 <= v <= 100:
            raise SurveyError(f"ratings.{s}: {v!r} is not a number in 0..100")
        out[s] = float(v)
    return out


def _check_likert(answers: Mapping[str, int], form: LikertForm) -> dict[str, int]:
    if not form.items:
        raise SurveyError("this study defines no Likert items")
    missing = [k for k in form.items if k not in answers]
    extra = sorted(set(answers) - set(form.items))
    if missing or extra:
        raise SurveyError(
            "answers: every Likert item needs one answer"
            + (f"; missing {', '.join(missing)}" if missing else "")
            + (f"; unknown {', '.join(extra)}" if extra else "")
        )
    for k, v in answers.items():
        if isinstance(v, bool) or not isinstance(v, int) or not 1 <= v <= form.scale:
            raise SurveyError(f"answers.{k}: {v!r} is not an integer in 1..{form.scale}")
    return {k: int(answers[k]) for k in form.items}


def validate(
    *,
    user: str,
    study: str,
    block: str,
    device: str,
    kind: str,
    t: float,
    ratings: Mapping[str, float],
    pairs: Sequence[str],
    answers: Mapping[str, int],
    likert: LikertForm | None,
) -> SurveyRecord:
    """The record to store for these answers, or `SurveyError` naming what is wrong."""
    if kind == "nasa_tlx":
        if answers:
            raise SurveyError("answers: a NASA-TLX survey has ratings (and pairs), not Likert answers")
        clean = _check_ratings(ratings)
        raw, score = tlx_scores(clean, pairs)
        return SurveyRecord(
            user, study, block, device, kind, t, ratings=clean, pairs=list(pairs), score=score, raw_tlx=raw
        )
    if kind == "likert":
        if ratings or pairs:
            raise SurveyError("ratings/pairs: a Likert survey has answers only")
        if likert is None:
            raise SurveyError("this gateway runs no study, so it has no Likert questionnaire")
        clean_answers = _check_likert(answers, likert)
        mean = sum(clean_answers.values()) / len(clean_answers)
        return SurveyRecord(
            user, study, block, device, kind, t, answers=clean_answers, scale=likert.scale, score=mean
        )
    raise SurveyError(f"kind: {kind!r} is not one of {', '.join(KINDS)}")


_encoder = msgspec.json.Encoder()
_decoder = msgspec.json.Decoder(SurveyRecord)


def encode(record: SurveyRecord) -> bytes:
    return _encoder.encode(record)


def decode_all(raw: Sequence[bytes | str]) -> list[SurveyRecord]:
    """A user's surveys list as read from Redis (unreadable entries are skipped)."""
    out = []
    for item in raw:
        try:
            out.append(_decoder.decode(item))
        except msgspec.DecodeError:
            continue
    return out
