"""The journal's fixed-layout rows read back as exactly what was appended, a step whose layout
changes mid-episode included, and a journal of an older worker (one packed array per key and step)
still becomes the same episode: a crash journal left across an upgrade must not be lost."""

from __future__ import annotations

import struct
import zlib
from pathlib import Path

import msgspec
import numpy as np
import pytest

from dataset.journal import Journal, StepRows, read_journal

RNG = np.random.default_rng(7)


def _step(i: int, stage_dtype: type = np.int64) -> dict:
    return {
        "action": RNG.normal(size=7),
        "state": RNG.normal(size=12),
        "raw_action": RNG.normal(size=7).astype(np.float32),
        "obs": {
            "robot0_eef_pos": RNG.normal(size=3),
            "cam": RNG.integers(0, 255, size=(2, 3, 3), dtype=np.uint8),
            "subgoal_stage": stage_dtype(i % 3),  # a 0-d value, as the worker records it
        },
        "target": {"pos": RNG.normal(size=3), "gripper": np.array([i % 2], dtype=float)},
        "reward": float(i % 2),
        "success": i == 4,
        "client_sent": 100.0 + i,
        "gateway_received": 100.5 + i,
        "worker_applied": 101.0 + i,
    }


def _check(path: Path, steps: list[dict]) -> None:
    ep, ended = read_journal(path)
    assert not ended and ep.num_samples == len(steps)
    np.testing.assert_array_equal(ep.actions, np.stack([s["action"] for s in steps]))
    np.testing.assert_array_equal(ep.states, np.stack([s["state"] for s in steps]))
    assert ep.raw_actions is not None and ep.raw_actions.dtype == np.float32
    np.testing.assert_array_equal(ep.raw_actions, np.stack([s["raw_action"] for s in steps]))
    assert list(ep.obs) == ["robot0_eef_pos", "cam", "subgoal_stage"]
    for key in ep.obs:
        np.testing.assert_array_equal(ep.obs[key], np.stack([np.atleast_1d(s["obs"][key]) for s in steps]))
    assert ep.obs["cam"].dtype == np.uint8 and ep.obs["cam"].shape == (len(steps), 2, 3, 3)
    assert ep.obs["subgoal_stage"].shape == (len(steps), 1)  # a scalar per step: (n, 1), as always
    for key in ("pos", "gripper"):
        np.testing.assert_array_equal(ep.targets[key], np.stack([s["target"][key] for s in steps]))
    np.testing.assert_array_equal(ep.rewards, [s["reward"] for s in steps])
    np.testing.assert_array_equal(ep.successes, [s["success"] for s in steps])
    np.testing.assert_array_equal(ep.client_sent, [s["client_sent"] for s in steps])
    np.testing.assert_array_equal(ep.gateway_received, [s["gateway_received"] for s in steps])
    np.testing.assert_array_equal(ep.worker_applied, [s["worker_applied"] for s in steps])
    ep.states[0, 0] = 1.0  # the arrays are the episode's own (a metric may write into them)


def test_rows_read_back_exactly(tmp_path: Path) -> None:
    steps = [_step(i) for i in range(6)]
    with Journal(tmp_path, session="s", episode_id="rows", fsync_interval_s=None) as j:
        for s in steps:
            j.append_step(**s)
    _check(j.path, steps)


def test_a_step_with_another_layout_gets_its_own_and_reads_back(tmp_path: Path) -> None:
    """A dtype or key change mid-episode writes a new layout frame rather than casting the value."""
    steps = [_step(i) for i in range(3)] + [_step(i, np.int32) for i in range(3, 5)] + [_step(5)]
    with Journal(tmp_path, session="s", episode_id="mixed", fsync_interval_s=None) as j:
        for s in steps:
            j.append_step(**s)
    kinds = [f["kind"] for f in _frames(j.path)]
    assert kinds.count("layout") == 3 and kinds.count("row") == 6
    _check(j.path, steps)
    assert read_journal(j.path)[0].obs["subgoal_stage"].dtype == np.int64  # the runs joined, not cast down


def test_a_ticks_rows_packed_at_once_are_each_journals_own_steps(tmp_path: Path) -> None:
    """A worker's tick packs every recorded slot's row at once (StepRows) and each journal writes
    its own: the same frames, byte for byte, as one append_step per slot, and each reads back as
    that slot's steps only."""
    ticks = [[_step(3 * t + j) for j in range(3)] for t in range(4)]  # 4 ticks of 3 slots

    def columns(tick: list[dict]) -> dict[str, np.ndarray]:
        cols = {"a": np.stack([s["action"] for s in tick]), "s": np.stack([s["state"] for s in tick]),
                "raw": np.stack([s["raw_action"] for s in tick])}  # fmt: skip
        cols.update({"o/" + k: np.stack([s["obs"][k] for s in tick]) for k in tick[0]["obs"]})
        cols.update({"tg/" + k: np.stack([s["target"][k] for s in tick]) for k in tick[0]["target"]})
        return cols

    batched = [Journal(tmp_path / "batch", session=f"s{j}", episode_id=f"e{j}", fsync_interval_s=None)
               for j in range(3)]  # fmt: skip
    single = [Journal(tmp_path / "one", session=f"s{j}", episode_id=f"e{j}", fsync_interval_s=None)
              for j in range(3)]  # fmt: skip
    for tick in ticks:
        times = [(s["client_sent"], s["gateway_received"], s["worker_applied"]) for s in tick]
        rows = StepRows(columns(tick), [s["reward"] for s in tick], [s["success"] for s in tick], times)
        assert len(rows) == 3
        for j, (journal, step) in enumerate(zip(batched, tick, strict=True)):
            journal.append_row(rows, j)
            single[j].append_step(**step)
    for j, (a, b) in enumerate(zip(batched, single, strict=True)):
        a.close(), b.close()
        assert _frames(a.path)[1:] == _frames(b.path)[1:]  # after the header (its start time differs)
        assert [f["kind"] for f in _frames(a.path)].count("layout") == 1  # one layout, then rows
        _check(a.path, [tick[j] for tick in ticks])


def test_steps_with_different_keys_are_refused(tmp_path: Path) -> None:
    with Journal(tmp_path, session="s", episode_id="keys", fsync_interval_s=None) as j:
        j.append_step(action=[1.0], state=[1.0], obs={"a": [1.0]})
        j.append_step(action=[1.0], state=[1.0], obs={"b": [1.0]})
    with pytest.raises(ValueError, match="different keys"):
        read_journal(j.path)


def _frames(path: Path) -> list[dict]:
    buf, pos, out = path.read_bytes(), 0, []
    while pos < len(buf):
        n, _ = struct.unpack_from("<II", buf, pos)
        out.append(msgspec.msgpack.decode(buf[pos + 8 : pos + 8 + n]))
        pos += 8 + n
    return out


def _packed(a: object) -> list:
    """An array as an older worker's journal held it: [dtype.str, shape, raw bytes]."""
    v = np.ascontiguousarray(a)
    return [v.dtype.str, list(v.shape), v.tobytes()]


def test_an_older_workers_journal_still_becomes_the_same_episode(tmp_path: Path) -> None:
    """The format before fixed-layout rows, written frame by frame as the docstring of
    dataset/journal.py described it (header, one `step` frame per step)."""
    steps = [_step(i) for i in range(5)]
    frames = [{"kind": "header", "session": "s", "episode_id": "old", "task": "lift"}]
    for s in steps:
        frames.append({
            "kind": "step",
            "a": _packed(np.asarray(s["action"], dtype=np.float64)),
            "s": _packed(np.asarray(s["state"], dtype=np.float64)),
            "o": {k: _packed(v) for k, v in s["obs"].items()},
            "r": s["reward"],
            "ok": s["success"],
            "t": [s["client_sent"], s["gateway_received"], s["worker_applied"]],
            "raw": _packed(s["raw_action"]),
            "tg": {k: _packed(np.asarray(v, dtype=np.float64)) for k, v in s["target"].items()},
        })
    path = tmp_path / "s-old.journal"
    with path.open("wb") as f:
        for frame in frames:
            payload = msgspec.msgpack.encode(frame)
            f.write(struct.pack("<II", len(payload), zlib.crc32(payload)) + payload)
    _check(path, steps)
    assert read_journal(path)[0].task == "lift"
