"""`cobalt tasks`: every installed task with its description, cameras, timestep and sub-goals."""

from __future__ import annotations

import json

import pytest

from cobalt.cli import main


def test_cobalt_tasks_lists_every_builtin_task_as_json(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["tasks", "--json", "--ticks", "0"]) == 0
    rows = {r["name"]: r for r in map(json.loads, capsys.readouterr().out.splitlines())}
    expected = {"lift", "stack", "cleanup", "mug_cleanup", "coffee", "pour", "assembly", "kitchen"}
    assert expected <= set(rows)
    for row in rows.values():
        assert {"front", "wrist"} <= set(row["cameras"]) and row["description"] and row["expert"]
        assert row["physics_timestep"] == pytest.approx(0.002)
    assert rows["stack"]["subgoals"] == ["red on blue", "green on red"]


def test_cobalt_tasks_measures_the_cost_per_slot(capsys: pytest.CaptureFixture[str]) -> None:
    from cobalt.catalog import measure_ms_per_slot
    from worker.tasks import get_task

    assert measure_ms_per_slot(get_task("lift"), slots=2, ticks=2) > 0.0
    assert main(["tasks", "--ticks", "1", "--slots", "1"]) == 0
    out = capsys.readouterr().out
    assert "ms/slot/tick" in out and "sub-goals: red on blue → green on red" in out
