"""bench_policy's choice of checkpoint: which epoch gets the 50 evaluation rollouts.

The helpers read robomimic train.py's own output and checkpoint names; the log excerpt below is in
the format robomimic 0.3.0 prints (copied from a run of the benchmark, numbers shortened).
"""

from __future__ import annotations

from pathlib import Path

import pytest

from benchmarks.bench_policy import best_checkpoint, checkpoint_epoch, rollout_scores

LOG = """Train Epoch 20
{
    "Loss": 0.0224,
    "Time_Epoch": 0.0064
}

Epoch 20 Rollouts took 0.16s (avg) with results:
Env: lift
{
    "Horizon": 70.3,
    "Return": 0.8,
    "Success_Rate": 0.8,
    "time": 0.16
}
save checkpoint to /tmp/runs/models/model_epoch_20.pth

Epoch 20 Memory Usage: 878 MB
Train Epoch 40
{
    "Loss": 0.0101
}

Epoch 40 Rollouts took 0.12s (avg) with results:
Env: lift
{
    "Return": 1.0,
    "Success_Rate": 1.0,
    "time": 0.12
}
Train Epoch 60
{
    "Loss": 0.0090
}

Epoch 60 Rollouts took 0.2s (avg) with results:
Env: lift
{
    "Success_Rate": 0.9
}
Train Epoch 80
{
    "Loss": 0.0085
}

Epoch 80 Rollouts took 0.1s (avg) with results:
Env: lift
{
    "Success_Rate": 1.0
}
"""


def test_rollout_scores_reads_every_epochs_success_rate() -> None:
    assert rollout_scores(LOG) == {20: 0.8, 40: 1.0, 60: 0.9, 80: 1.0}
    assert rollout_scores('Train Epoch 1\n{\n "Loss": 1.0\n}\n') == {}


def test_checkpoint_epoch_reads_plain_and_best_suffixed_names() -> None:
    assert checkpoint_epoch(Path("models/model_epoch_30.pth")) == 30
    assert checkpoint_epoch(Path("model_epoch_7_lift_success_0.9.pth")) == 7
    with pytest.raises(ValueError, match="not a robomimic checkpoint"):
        checkpoint_epoch(Path("last.pth"))


def test_best_checkpoint_takes_the_best_rollouts_and_the_later_of_ties() -> None:
    ckpts = [Path(f"model_epoch_{e}.pth") for e in (20, 40, 60, 80, 100)]
    scores = rollout_scores(LOG)  # 100 has no score (train.py stopped before its rollouts)
    assert best_checkpoint(ckpts, scores) == Path("model_epoch_80.pth")
    assert best_checkpoint(ckpts[:3], scores) == Path("model_epoch_40.pth")
    assert best_checkpoint(ckpts, {}) == Path("model_epoch_100.pth")  # no rollouts: the last
    with pytest.raises(ValueError):
        best_checkpoint([], scores)
