"""The policy loop as one command: `python -m benchmarks.bench_policy` collects, filters, trains, evaluates.

A tiny run (2 expert demos through a real Redis, worker and gateway; 2 epochs of a 16-wide BC-RNN;
2 evaluation rollouts in our env) checks that the loop runs end to end and reports what it did; it
says nothing about how well a policy learns (docs/benchmarks.md measures that). Runs where robomimic
is installed (`.venv-rl`, docs/policy.md); CI's default install has no torch, so there it is skipped.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import h5py
import pytest

pytest.importorskip("robomimic", reason="robomimic is an optional extra: pip install -e .[robomimic]")
from tests.integration.conftest import ROOT

pytestmark = [pytest.mark.slow, pytest.mark.timeout(900)]


def test_bench_policy_collects_trains_and_rolls_out_in_our_env(tmp_path: Path) -> None:
    out, work = tmp_path / "out", tmp_path / "work"
    cmd = [
        sys.executable,
        "-m",
        "benchmarks.bench_policy",
        *("--task", "lift", "--demos", "2", "--slots", "2", "--epochs", "2", "--steps-per-epoch", "3"),
        *("--batch-size", "8"),
        *("--rnn-hidden", "16", "--lr", "1e-3", "--no-gmm", "--save-every", "1", "--train-rollouts", "1"),
        *("--rollouts", "2", "--horizon", "20", "--out", str(out), "--work", str(work)),
    ]
    res = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=800)
    assert res.returncode == 0, res.stdout[-4000:] + res.stderr[-4000:]
    for step in ("1/4 collecting", "2/4 filter", "3/4 robomimic train.py", "4/4 robomimic run_trained_agent"):
        assert step in res.stdout, res.stdout[-3000:]  # progress, step by step
    assert "| lift | BC-RNN low-dim, LSTM 2x16, L2 |" in res.stdout  # the table

    with h5py.File(work / "data" / "lift-bench.hdf5", "r") as f:  # recorded through the gateway
        successful = [g for g in f["data"].values() if g.attrs.get("success")]
    assert len(successful) == 2  # the scripted expert solved both

    summary = json.loads((out / "policy_lift_bc_rnn_l2.json").read_text())
    assert summary["successful"] == 2 and summary["kept"] >= 1
    assert summary["epochs_trained"] == 2 and summary["checkpoint_epoch"] in (1, 2)
    assert set(summary["train_rollout_success"]) == {"1", "2"}  # every checkpoint was rolled out
    ev = summary["eval"]  # run_trained_agent's rollouts in our env, averaged
    assert 1 <= ev["Horizon"] <= 20 and ev["Num_Success"] in (0, 1, 2)
    assert ev["Success_Rate"] == ev["Num_Success"] / 2
    assert "rollout exception" not in (work / "eval.log").read_text()  # robomimic swallows those
    assert (out / "policy_lift_bc_rnn_l2.png").stat().st_size > 10_000
