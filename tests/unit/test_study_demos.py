"""The report from the recorded demos (study/demos.py): per device and group, and the paired device
comparison, which finds an injected device effect and none where there is none (seeded synthetic
participants, study/synthetic.py `demos`)."""

from __future__ import annotations

import math

import pytest

from protocol.study import assign, parse_study
from protocol.survey import SurveyRecord
from study.demos import DemoRecord, analyse_demos, cells
from study.stats import paired, sign_flip_p
from study.synthetic import demos

STUDY = parse_study(
    {
        "study": {
            "name": "dev", "seed": 5, "devices": ["keyboard", "gamepad"],
            "participants": [f"p{i:02d}" for i in range(12)], "eval_tasks": ["eval_position"],
            "repetitions": 1, "tasks": [{"task": "lift", "repetitions": 5}],
        },
        "conditions": {"curriculum": {"training": ["calib_position"]}, "control": {}},
    }
)  # fmt: skip
WHO = assign(STUDY)


def test_cells_count_what_a_user_would_count() -> None:
    p = STUDY.participants[0]
    recs = [
        DemoRecord(p, "keyboard", "lift", True, "end", {"completion_time_s": 10, "path_length_m": 1.0}),
        DemoRecord(p, "keyboard", "lift", True, "end", {"completion_time_s": 20, "path_length_m": 2.0}),
        DemoRecord(p, "keyboard", "lift", False, "reset", {"completion_time_s": 99, "path_length_m": 3.0}),
        DemoRecord(p, "keyboard", "lift", True, "discard", {"completion_time_s": 1}),  # no demo
        DemoRecord(p, "keyboard", "stack", True, "end", {}),  # not a task of the study
        DemoRecord("stranger", "keyboard", "lift", True, "end", {}),  # not a participant
        DemoRecord(p, "phone", "lift", True, "end", {}),  # not a device of the study
    ]
    [c] = cells(STUDY, WHO, recs)
    assert (c.participant, c.device, c.task, c.condition) == (p, "keyboard", "lift", WHO[p].condition)
    assert c.demos == 3 and c.success == pytest.approx(2 / 3) and c.resets == 1
    assert c.completion_time_s == 15  # the successful demos' only: a failure has no completion
    assert c.path_length_m == 2.0 and math.isnan(c.jitter_trans_mps2)  # unmeasured is NaN, never 0


@pytest.mark.parametrize("use_scipy", [True, False])
@pytest.mark.parametrize(("effect", "found"), [(0.3, True), (0.0, False)])
def test_an_injected_device_effect_is_found_and_a_null_one_is_not(
    effect: float, found: bool, use_scipy: bool
) -> None:
    if use_scipy:
        pytest.importorskip("scipy")
    recorded = demos(STUDY, WHO, seed=1, device_effect=effect)
    a = analyse_demos(STUDY, WHO, recorded, seed=5, use_scipy=use_scipy)
    by = {(t.task, t.metric): t for t in a.tests}
    for metric in ("completion_time_s", "path_length_m", "jitter_trans_mps2"):
        r = by[("lift", metric)].result
        assert r.n_a == 12 and r.alternative == "two-sided"
        assert r.method == ("paired_t" if use_scipy else "sign_flip")
        assert r.significant is found, (metric, r)
        if found:
            assert r.mean_b > r.mean_a  # the gamepad (second device) is the slower one
    assert not by[("lift", "success")].result.significant  # success was the same with both
    groups = {(s.device, s.condition) for s in a.summary}
    assert groups == {(d, c.name) for d in STUDY.devices for c in STUDY.conditions}


def test_the_paired_test_uses_the_pairs_not_the_groups() -> None:
    # each participant is 1 s slower with b, but participants differ by far more than 1 s:
    # a two-sample test would drown it, the paired one finds it
    a = [10.0, 20.0, 30.0, 40.0, 50.0, 60.0]
    b = [x + 1.0 + 0.1 * (i % 2) for i, x in enumerate(a)]
    assert paired(a, b, use_scipy=False).significant
    assert sign_flip_p(a, a[::-1]) > 0.05
    with pytest.raises(ValueError, match="differ in length"):
        paired([1.0, 2.0], [1.0])
    assert math.isnan(paired([1.0], [2.0]).p)  # one pair: no test, never a made-up p


def test_questionnaires_are_compared_per_device_within_participants() -> None:
    surveys = {}
    for i, p in enumerate(STUDY.participants):
        recs = []
        for dev, base in (("keyboard", 40.0), ("gamepad", 60.0 + i % 3)):
            block = "b1" if WHO[p].devices[0] == dev else "b2"
            recs.append(SurveyRecord(p, "dev", block, dev, "nasa_tlx", 1.0, score=base + i))
        recs.append(SurveyRecord(p, "dev", "b1", WHO[p].devices[0], "nasa_tlx", 0.5, score=0.0))  # older
        surveys[p] = recs
    a = analyse_demos(STUDY, WHO, demos(STUDY, WHO, seed=1), surveys, use_scipy=False)
    [t] = [t for t in a.tests if t.metric == "nasa_tlx"]
    assert t.result.significant
    assert (t.result.mean_a, t.result.mean_b) == pytest.approx((45.5, 66.5))  # each block's latest answer
