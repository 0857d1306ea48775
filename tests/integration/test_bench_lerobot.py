"""LeRobot ACT from our LeRobot export as one command: `python -m benchmarks.bench_lerobot`.

A tiny run (2 expert demos through a real Redis, worker and gateway; 6 LeRobot training steps of a
32-wide ACT; 2 rollouts in our env) checks that the loop runs end to end: our export loads as a
LeRobotDataset with the policy's action chunks, LeRobot's own training step runs on it, the trained
policy drives `cobalt/Lift-v0` through LeRobot's pre/post-processors, and what it saved loads back
with LeRobot's `from_pretrained`. It says nothing about how well ACT learns (docs/benchmarks.md
measures that). Runs where lerobot is installed (the `.venv-lerobot` of docs/policy.md); CI's default
install has no torch, so there it is skipped with that reason.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("lerobot", reason="lerobot is an optional extra (torch): pip install -e .[lerobot]")
from tests.integration.conftest import ROOT

pytestmark = [pytest.mark.slow, pytest.mark.timeout(900)]


def test_bench_lerobot_exports_trains_act_and_rolls_out_in_our_env(tmp_path: Path) -> None:
    out, work = tmp_path / "out", tmp_path / "work"
    cmd = [
        sys.executable,
        "-m",
        "benchmarks.bench_lerobot",
        *("--task", "lift", "--demos", "2", "--slots", "2", "--steps", "6", "--batch-size", "4"),
        *("--dim", "32", "--layers", "1", "--chunk", "5", "--action-steps", "5"),
        *("--eval-every", "3", "--train-rollouts", "1", "--rollouts", "2", "--horizon", "12"),
        *("--out", str(out), "--work", str(work)),
    ]
    res = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=800)
    assert res.returncode == 0, res.stdout[-4000:] + res.stderr[-4000:]
    for step in (
        "1/5 collecting",
        "2/5 filter",
        "3/5 LeRobot v3.0 export",
        "4/5 LeRobot ACT",
        "5/5 2 rollouts",
    ):
        assert step in res.stdout, res.stdout[-3000:]  # progress, step by step
    assert "| lift | LeRobot ACT, state + environment_state (ACT dim 32," in res.stdout  # the table
    assert "inputs ['observation.environment_state', 'observation.state']" in res.stdout

    summary = json.loads((out / "lerobot_act_lift.json").read_text())
    assert summary["successful"] == 2 and summary["kept"] >= 1 and summary["steps"] == 6
    assert set(summary["train_rollout_success"]) == {"3", "6"}  # rolled out during training too
    ev = summary["eval"]
    assert ev["n"] == 2 and ev["success"] in (0, 1, 2) and ev["success_rate"] == ev["success"] / 2
    assert summary["paper_success"] == 0.88
    assert (out / "lerobot_act_lift.png").stat().st_size > 10_000

    from lerobot.policies.act.modeling_act import ACTPolicy

    policy = ACTPolicy.from_pretrained(work / "train" / "final")  # what it saved is a LeRobot policy
    assert policy.config.chunk_size == 5 and policy.config.dim_model == 32
    assert set(policy.config.input_features) == {"observation.state", "observation.environment_state"}
