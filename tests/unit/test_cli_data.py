"""`cobalt data filter` and `cobalt data stats` as a user types them, on a real demo file."""

from __future__ import annotations

import json
import math
from pathlib import Path

import h5py
import pytest

from cobalt.cli import main
from dataset.robomimic import DemoFileWriter, list_masks, make_env_args, read_mask
from tests.unit.test_filtering_stats import synthetic_episode


@pytest.fixture
def demos(tmp_path: Path) -> Path:
    path = tmp_path / "demos.hdf5"
    w = DemoFileWriter(path, make_env_args("lift"))
    for i in range(4):
        ep = synthetic_episode(5 + i, seed=i, success=i != 1)
        ep.end_reason = "reset" if i == 3 else "end"
        if i == 1:
            ep.operator = "bob"  # bob's only demo failed: his mean completion time is undefined
        ep.metrics["latency_mean_s"] = math.nan  # unmeasured
        w.append_demo(ep)
    return path


@pytest.mark.parametrize(
    ("rule", "says"),
    [
        ("path_length_m < 3", "cannot parse filter rule"),
        ("path_lenght_m<=p50", "no attribute or metric 'path_lenght_m'"),
        ("path_length_m<=short", "neither a number nor a percentile"),
    ],
)
def test_a_bad_rule_is_one_line_naming_what_is_valid(
    demos: Path, rule: str, says: str, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["data", "filter", str(demos), "--key", "k", "--rule", rule]) == 2
    err = capsys.readouterr().err
    assert says in err and len(err.strip().splitlines()) == 1 and "Traceback" not in err
    if "no attribute" in says:
        assert "path_length_m" in err and "operator" in err  # the valid names are listed
    assert "k" not in list_masks(demos)


def test_equality_on_numbers_and_deleting_a_mask(demos: Path, capsys: pytest.CaptureFixture[str]) -> None:
    for rule in ("success==1", "success==1.0"):
        assert main(["data", "filter", str(demos), "--key", "ok", "--rule", rule]) == 0
        assert read_mask(demos, "ok") == ["demo_0", "demo_2", "demo_3"]
    assert (
        main(
            ["data", "filter", str(demos), "--key", "ok", "--rule", "success", "--rule", "end_reason!=reset"]
        )
        == 0
    )
    assert read_mask(demos, "ok") == ["demo_0", "demo_2"]  # repeated rules are ANDed
    assert main(["data", "filter", str(demos), "--delete", "ok"]) == 0
    assert "ok" not in list_masks(demos)
    with h5py.File(demos) as f:
        assert len(f["data"]) == 4  # demos untouched
    assert main(["data", "filter", str(demos), "--delete", "ok"]) == 2
    assert "no mask 'ok'" in capsys.readouterr().err


def test_filter_help_says_repeated_rules_are_anded(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit):
        main(["data", "filter", "--help"])
    out = " ".join(capsys.readouterr().out.split())
    assert "repeated rules are ANDed" in out and "--delete KEY" in out


def test_stats_json_is_strict_json_with_null_for_undefined(
    demos: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["data", "stats", str(demos), "--json"]) == 0
    text = capsys.readouterr().out
    assert "NaN" not in text
    table = json.loads(text, parse_constant=lambda c: pytest.fail(f"non-JSON constant {c}"))
    bob = next(r for r in table["operator"] if r["operator"] == "bob")
    assert bob["demos"] == 1 and bob["mean_completion_s"] is None  # NaN in the table, null in JSON
    reasons = {r["end_reason"]: r["demos"] for r in table["end_reason"]}
    assert reasons == {"end": 3, "reset": 1, "ALL": 4}
