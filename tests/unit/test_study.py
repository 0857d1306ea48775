"""The study's pure cores: definition, assignment, plan, questionnaires, statistics and the analysis.

The effect tests use synthetic participants (study/synthetic.py) with a known, injected effect: the
report must find it (p < 0.05), with scipy's Welch test and with the permutation fallback, and must
not find one where none was injected. Seeded, so each run is the same.
"""

from __future__ import annotations

import math
from collections import Counter
from pathlib import Path

import pytest

from protocol.study import StudyError, assign, load_study, parse_study, plan
from protocol.survey import TLX_PAIRS, TLX_SUBSCALES, LikertForm, SurveyError, tlx_scores, validate
from study.analysis import analyse, split_phases
from study.report import write
from study.stats import greater, permutation_p, welch_t
from study.synthetic import Population, population

EXAMPLE = Path(__file__).parents[2] / "docs" / "examples" / "study.toml"


def doc(**over: object) -> dict:
    study = {
        "name": "s1",
        "seed": 3,
        "devices": ["keyboard", "gamepad"],
        "participants": [f"p{i:02d}" for i in range(24)],
        "eval_tasks": ["eval_position"],
        "repetitions": 3,
    }
    study.update(over)
    return {
        "study": study,
        "conditions": {"curriculum": {"training": ["calib_position", "calib_pose"]}, "control": {}},
        "likert": {"scale": 5, "items": {"easy": "It was easy.", "fast": "I was fast."}},
    }


# ---------------------------------------------------------------- definition


def test_the_example_study_parses_and_infers_treatment_and_control() -> None:
    s = load_study(EXAMPLE)
    assert s is not None and s.treatment == "curriculum" and s.control == "control"
    assert s.likert.scale == 7 and len(s.likert.items) == 3
    assert parse_study(doc()).treatment == "curriculum"


@pytest.mark.parametrize(
    ("change", "words"),
    [
        ({"name": "Bad Name"}, "study.name"),
        ({"devices": ["keyboard", "joystick"]}, "unknown joystick"),
        ({"participants": ["p1", "p1"]}, "twice"),
        ({"participants": []}, "must not be empty"),
        ({"repetitions": 0}, "positive integer"),
        ({"eval_tasks": ["calib_pose"]}, "also a pre/post test task"),
        ({"treatment": "nope", "control": "control"}, "two different conditions"),
        ({"tasks": [{"repetitions": 2}]}, "study.tasks"),
    ],
)
def test_a_malformed_study_is_a_typed_error_naming_the_field(change: dict, words: str) -> None:
    with pytest.raises(StudyError, match=words):
        parse_study(doc(**change))


def test_bad_likert_and_missing_tables_are_typed_errors(tmp_path: Path) -> None:
    bad = doc()
    bad["likert"]["scale"] = 6
    with pytest.raises(StudyError, match=r"likert\.scale"):
        parse_study(bad)
    with pytest.raises(StudyError, match=r"\[study\]"):
        parse_study({})
    one = doc()
    del one["conditions"]["control"]
    with pytest.raises(StudyError, match="two"):
        parse_study(one)
    broken = tmp_path / "s.toml"
    broken.write_text("[study\n")
    with pytest.raises(StudyError, match=r"s\.toml"):
        load_study(broken)
    assert load_study("") is None


# ---------------------------------------------------------------- assignment and plan


def test_assignment_is_balanced_counterbalanced_and_reproducible_from_the_seed() -> None:
    s = parse_study(doc())
    a = assign(s)
    assert set(a) == set(s.participants)
    assert Counter(x.condition for x in a.values()) == {"curriculum": 12, "control": 12}
    for cond in ("curriculum", "control"):
        orders = Counter(x.devices for x in a.values() if x.condition == cond)
        assert orders == {("keyboard", "gamepad"): 6, ("gamepad", "keyboard"): 6}
    assert assign(parse_study(doc())) == a  # same file, same assignment
    other = assign(parse_study(doc(seed=4)))
    assert other != a and Counter(x.condition for x in other.values()) == {"curriculum": 12, "control": 12}


def test_odd_group_sizes_differ_by_at_most_one() -> None:
    a = assign(parse_study(doc(participants=[f"p{i}" for i in range(7)])))
    sizes = Counter(x.condition for x in a.values())
    assert sorted(sizes.values()) == [3, 4]


def test_the_plan_puts_training_between_pre_and_post_test_per_device_block() -> None:
    s = parse_study(doc(tasks=[{"task": "lift", "repetitions": 5}]))
    a = assign(s)
    trained = next(x for x in a.values() if x.condition == "curriculum")
    steps = plan(s, trained)
    b1 = [(st.phase, st.task or st.questionnaire, st.device) for st in steps if st.block == "b1"]
    dev = trained.devices[0]
    assert b1 == [
        ("pre", "eval_position", dev),
        ("training", "calib_position", dev),
        ("training", "calib_pose", dev),
        ("post", "eval_position", dev),
        ("task", "lift", dev),
        ("survey", "nasa_tlx", dev),
        ("survey", "likert", dev),
    ]
    assert {st.device for st in steps if st.block == "b2"} == {trained.devices[1]}
    control = next(x for x in a.values() if x.condition == "control")
    assert not [st for st in plan(s, control) if st.phase == "training"]


# ---------------------------------------------------------------- questionnaires


def tlx(**kw: object) -> dict:
    base = dict(user="u", study="s1", block="b1", device="keyboard", t=1.0, pairs=(), answers={}, likert=None)
    base.update(kw)
    return base


def test_raw_and_weighted_tlx() -> None:
    ratings = dict(zip(TLX_SUBSCALES, (80, 20, 50, 40, 60, 10), strict=True))
    rec = validate(kind="nasa_tlx", ratings=ratings, **tlx())
    assert rec.raw_tlx == pytest.approx(260 / 6) and rec.score == rec.raw_tlx
    # mental wins all its 5 comparisons, physical none, ...: weights 5,0,2,3,4,1 (sum 15)
    wins = {"mental": 5, "physical": 0, "temporal": 2, "performance": 3, "effort": 4, "frustration": 1}
    pairs = [a if wins[a] > wins[b] else b for a, b in TLX_PAIRS]
    rec = validate(kind="nasa_tlx", ratings=ratings, **tlx(pairs=pairs))
    expected = (5 * 80 + 0 * 20 + 2 * 50 + 3 * 40 + 4 * 60 + 1 * 10) / 15
    assert rec.score == pytest.approx(expected) and tlx_scores(ratings, pairs)[1] == pytest.approx(expected)


@pytest.mark.parametrize(
    ("ratings", "pairs", "words"),
    [
        ({s: 50 for s in TLX_SUBSCALES[:5]}, (), "missing frustration"),
        ({**{s: 50 for s in TLX_SUBSCALES}, "fun": 3}, (), "unknown fun"),
        ({**{s: 50 for s in TLX_SUBSCALES}, "effort": 101}, (), "ratings.effort"),
        ({**{s: 50 for s in TLX_SUBSCALES}, "effort": math.nan}, (), "ratings.effort"),
        ({s: 50 for s in TLX_SUBSCALES}, ["mental"] * 3, "15"),
        ({s: 50 for s in TLX_SUBSCALES}, ["effort"] * 15, r"pairs\[0\]"),
    ],
)
def test_bad_tlx_answers_are_typed_errors(ratings: dict, pairs: object, words: str) -> None:
    with pytest.raises(SurveyError, match=words):
        validate(kind="nasa_tlx", ratings=ratings, **tlx(pairs=pairs))


def test_likert_answers_are_checked_against_the_studys_items() -> None:
    form = LikertForm(scale=5, items={"easy": "It was easy.", "fast": "I was fast."})
    rec = validate(kind="likert", ratings={}, **tlx(answers={"easy": 4, "fast": 2}, likert=form))
    assert rec.score == 3.0 and rec.scale == 5
    for answers, words in (({"easy": 4}, "missing fast"), ({"easy": 6, "fast": 1}, "1..5"),
                           ({"easy": 1, "fast": 1, "x": 1}, "unknown x")):  # fmt: skip
        with pytest.raises(SurveyError, match=words):
            validate(kind="likert", ratings={}, **tlx(answers=answers, likert=form))
    with pytest.raises(SurveyError, match="no study"):
        validate(kind="likert", ratings={}, **tlx(answers={"easy": 1}))
    with pytest.raises(SurveyError, match="kind"):
        validate(kind="sus", ratings={}, **tlx())


# ---------------------------------------------------------------- statistics


def test_welch_one_sided_matches_scipy_and_the_permutation_fallback_agrees() -> None:
    from scipy import stats

    a = [5.1, 6.3, 7.0, 5.8, 6.6, 7.4, 6.1, 5.9]
    b = [4.2, 5.0, 4.8, 5.5, 4.1, 4.9, 5.2]
    t, df = welch_t(a, b)
    ref = stats.ttest_ind(a, b, equal_var=False, alternative="greater")
    assert t == pytest.approx(ref.statistic) and df == pytest.approx(ref.df)
    with_scipy, without = greater(a, b), greater(a, b, use_scipy=False)
    assert with_scipy.method == "welch_t" and with_scipy.p == pytest.approx(ref.pvalue)
    assert without.method == "permutation" and without.p < 0.01 and without.statistic == pytest.approx(t)
    assert greater(b, a).p > 0.95 and greater(b, a, use_scipy=False).p > 0.95  # the other direction
    assert permutation_p(a, b, seed=1) == permutation_p(a, b, seed=1)


def test_too_few_values_give_no_test_rather_than_a_number() -> None:
    r = greater([1.0], [2.0, 3.0])
    assert math.isnan(r.p) and not r.significant and "too few" in r.method


# ---------------------------------------------------------------- the analysis on synthetic participants


def run(effect: float, use_scipy: bool = True, seed: int = 11):
    s = parse_study(doc())
    a = assign(s)
    attempts, surveys = population(s, a, Population(effect=effect), seed)
    return s, a, attempts, analyse(s, a, attempts, surveys, seed=0, use_scipy=use_scipy)


@pytest.mark.parametrize("use_scipy", [True, False])
def test_an_injected_training_effect_is_detected(use_scipy: bool) -> None:
    *_, an = run(effect=0.3, use_scipy=use_scipy)
    assert an.tests["time_improvement"].significant, an.tests
    assert an.tests["post_time"].significant
    assert an.tests["time_improvement"].mean_a > an.tests["time_improvement"].mean_b > 0  # practice helps all
    assert not an.missing and len(an.improvement) == 24


@pytest.mark.parametrize("use_scipy", [True, False])
@pytest.mark.parametrize("seed", [11, 12, 13])
def test_no_effect_is_reported_where_none_was_injected(use_scipy: bool, seed: int) -> None:
    *_, an = run(effect=0.0, use_scipy=use_scipy, seed=seed)
    assert not an.tests["time_improvement"].significant, an.tests["time_improvement"]
    assert not an.tests["post_time"].significant


def test_an_effect_in_the_control_group_is_not_credited_to_the_treatment() -> None:
    s = parse_study(doc())
    swapped = parse_study(doc(treatment="control", control="curriculum"))
    a = assign(s)
    attempts, surveys = population(s, a, Population(effect=0.3), 11)  # the curriculum group improves
    an = analyse(swapped, a, attempts, surveys)
    assert not an.tests["time_improvement"].significant and an.tests["time_improvement"].p > 0.95


def test_phases_follow_attempt_order_and_training_attempts_are_not_tests() -> None:
    s, a, attempts, _ = run(effect=0.3)
    p = next(p for p in s.participants if a[p].condition == "curriculum")
    phases = split_phases(s, attempts[p])
    dev = a[p].devices[0]
    pre, post = phases[("pre", "eval_position", dev)], phases[("post", "eval_position", dev)]
    assert len(pre) == len(post) == 3 and max(x.t for x in pre) < min(x.t for x in post)
    calib = [x for x in attempts[p] if x.task.startswith("calib")]
    assert calib and all(x not in pre + post for x in calib)


def test_a_participant_without_a_post_test_is_listed_as_missing_not_counted() -> None:
    s, a, attempts, _ = run(effect=0.3)
    attempts = dict(attempts)
    attempts["p00"] = [x for x in attempts["p00"] if x.task != "eval_position"][:0]
    an = analyse(s, a, attempts)
    assert an.missing == ["p00"] and "p00" not in an.improvement


def test_the_report_files_show_the_effect(tmp_path: Path) -> None:
    *_, an = run(effect=0.3)
    paths = write(an, tmp_path)
    names = {p.name for p in paths}
    assert {"report.md", "participants.csv", "summary.csv", "tests.csv", "time.png", "success.png",
            "tlx.png", "likert.png"} <= names  # fmt: skip
    for p in paths:
        if p.suffix == ".png":
            assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    md = (tmp_path / "report.md").read_text()
    row = next(line for line in md.splitlines() if "time gain is greater" in line)
    assert row.endswith("| yes |")
    assert "| curriculum | keyboard | post | 12 |" in md
    assert (tmp_path / "tests.csv").read_text().splitlines()[1].startswith("time_improvement,")


def test_a_resent_questionnaire_counts_once_with_its_latest_answers() -> None:
    import msgspec

    s, a, attempts, _ = run(effect=0.0)
    _, surveys = population(s, a, Population(), 11)
    first = next(r for r in surveys["p00"] if r.kind == "nasa_tlx")
    resent = msgspec.structs.replace(first, t=first.t + 5, score=99.0)
    an = analyse(s, a, attempts, {"p00": [*surveys["p00"], resent]})
    cond = a["p00"].condition
    assert an.tlx[(cond, first.device)] == [99.0]
