"""Export synthetic demos to LeRobotDataset v3.0 and read the result back with pyarrow and PyAV."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from dataset.episode import Episode
from dataset.lerobot import export_lerobot
from dataset.robomimic import DemoFileWriter, make_env_args, read_demos, write_mask

LENGTHS = (5, 7, 4)


def make_file(tmp_path: Path, image: bool) -> Path:
    path = tmp_path / "demos.hdf5"
    w = DemoFileWriter(path, make_env_args("lift"))
    rng = np.random.default_rng(0)
    for i, n in enumerate(LENGTHS):
        obs = {"eef_pos": rng.normal(size=(n, 3)), "gripper": rng.normal(size=(n, 1))}
        if image:
            obs["agentview_image"] = np.full((n, 64, 64, 3), 40 * i, dtype=np.uint8)
        w.append_demo(Episode(
            actions=rng.uniform(-1, 1, (n, 4)), states=rng.normal(size=(n, 6)), obs=obs,
            rewards=np.arange(n, dtype=float), worker_applied=np.arange(n) / 20.0,
            task="lift" if i < 2 else "stack", success=i == 0,
        ))
    return path


def test_export_lowdim(tmp_path: Path) -> None:
    src = make_file(tmp_path, image=False)
    out = tmp_path / "lerobot"
    info = export_lerobot(src, out, task_descriptions={"lift": "lift the cube"}, robot_type="panda")
    total = sum(LENGTHS)
    t = pq.read_table(out / "data/chunk-000/file-000.parquet")
    assert t.num_rows == total == info["total_frames"]
    disk = json.loads((out / "meta/info.json").read_text())
    assert disk == info
    assert disk["codebase_version"] == "v3.0" and disk["fps"] == 20
    assert disk["total_episodes"] == 3 and disk["total_tasks"] == 2 and disk["splits"] == {"train": "0:3"}
    assert disk["video_path"] is None and disk["data_path"].endswith("file-{file_index:03d}.parquet")
    assert disk["features"]["observation.state"]["shape"] == [4]
    assert disk["features"]["observation.state"]["names"][:3] == ["eef_pos_0", "eef_pos_1", "eef_pos_2"]
    assert disk["features"]["action"] == {"dtype": "float32", "shape": [4],
                                          "names": ["action_0", "action_1", "action_2", "action_3"]}
    cols = set(t.column_names)
    assert {"observation.state", "action", "timestamp", "frame_index", "episode_index", "index",
            "task_index", "next.done", "next.reward"} <= cols
    assert cols == {k for k, f in disk["features"].items() if f["dtype"] != "video"}
    d = t.to_pydict()
    assert d["index"] == list(range(total))
    assert d["episode_index"] == [0] * 5 + [1] * 7 + [2] * 4
    assert d["frame_index"][:6] == [0, 1, 2, 3, 4, 0]
    assert d["next.done"][4] and not d["next.done"][3]
    assert d["timestamp"][6] == pytest.approx(1 / 20)
    assert d["task_index"] == [0] * 12 + [1] * 4

    eps = pq.read_table(out / "meta/episodes/chunk-000/file-000.parquet").to_pydict()
    assert eps["length"] == list(LENGTHS) and eps["dataset_from_index"] == [0, 5, 12]
    assert eps["dataset_to_index"] == [5, 12, 16] and eps["tasks"][0] == ["lift the cube"]
    assert eps["stats/action/mean"][0] == pytest.approx(np.mean(d["action"][:5], axis=0), abs=1e-6)
    tasks = pq.read_table(out / "meta/tasks.parquet")
    assert tasks.to_pydict() == {"task_index": [0, 1], "task": ["lift the cube", "stack"]}
    assert b"pandas" in tasks.schema.metadata

    stats = json.loads((out / "meta/stats.json").read_text())
    act = np.array(d["action"])
    assert stats["action"]["mean"] == pytest.approx(act.mean(0), abs=1e-6)
    assert stats["action"]["std"] == pytest.approx(act.std(0), abs=1e-6)
    assert stats["action"]["min"] == pytest.approx(act.min(0)) and stats["action"]["count"] == [total]
    assert set(stats) >= {"observation.state", "action", "timestamp", "index"}


def test_export_with_video_and_mask(tmp_path: Path) -> None:
    av = pytest.importorskip("av")
    src = make_file(tmp_path, image=True)
    write_mask(src, "two", ["demo_0", "demo_2"])
    out = tmp_path / "lerobot"
    info = export_lerobot(src, out, fps=20, mask="two")
    assert info["total_episodes"] == 2 and info["total_frames"] == 9
    key = "observation.images.agentview"
    feat = info["features"][key]
    assert feat["dtype"] == "video" and feat["shape"] == [64, 64, 3]
    assert feat["info"]["video.fps"] == 20 and feat["info"]["video.height"] == 64
    assert info["video_path"] == "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
    assert pq.read_table(out / "data/chunk-000/file-000.parquet").num_rows == 9
    mp4 = out / f"videos/{key}/chunk-000/file-000.mp4"
    with av.open(str(mp4)) as c:
        frames = [f.to_ndarray(format="rgb24") for f in c.decode(video=0)]
    assert len(frames) == 9  # frame count == row count
    assert abs(int(frames[0].mean()) - 0) < 8 and abs(int(frames[-1].mean()) - 80) < 8
    eps = pq.read_table(out / "meta/episodes/chunk-000/file-000.parquet").to_pydict()
    assert eps[f"videos/{key}/from_timestamp"] == [0.0, 5 / 20]
    assert eps[f"videos/{key}/to_timestamp"] == [5 / 20, 9 / 20]
    stats = json.loads((out / "meta/stats.json").read_text())
    assert np.array(stats[key]["mean"]).shape == (3, 1, 1)
    assert np.array(stats[key]["max"]).ravel() == pytest.approx([80 / 255] * 3)


def test_data_files_roll_over(tmp_path: Path) -> None:
    src = make_file(tmp_path, image=False)
    out = tmp_path / "lerobot"
    export_lerobot(src, out, data_files_size_in_mb=1e-6, chunks_size=2)
    files = sorted(p.relative_to(out).as_posix() for p in (out / "data").rglob("*.parquet"))
    assert files == ["data/chunk-000/file-000.parquet", "data/chunk-000/file-001.parquet",
                     "data/chunk-001/file-000.parquet"]
    eps = pq.read_table(out / "meta/episodes/chunk-000/file-000.parquet").to_pydict()
    assert eps["data/chunk_index"] == [0, 0, 1] and eps["data/file_index"] == [0, 1, 0]
    assert sum(pq.read_table(out / f).num_rows for f in files) == sum(LENGTHS)


def test_lerobot_observation_is_the_exported_layout_and_reads_a_live_env(tmp_path: Path) -> None:
    """A policy trained on an export gets its input from a live env through `lerobot_observation`:
    the export's columns are that function of the recorded obs, and a CobaltEnv observation (a batch
    of one) gives rows of the exported widths, with the cube where the simulator has it."""
    from dataset.lerobot import ENVIRONMENT_STATE, lerobot_observation
    from worker.gym_env import CobaltEnv

    src = make_file(tmp_path, image=False)
    out = tmp_path / "lerobot"
    info = export_lerobot(src, out, state_keys=["gripper", "eef_pos"], environment_state_keys=())
    assert info["features"]["observation.state"]["names"][0] == "gripper_0"  # the order asked for
    d = pq.read_table(out / "data/chunk-000/file-000.parquet").to_pydict()
    _, first = next(iter(read_demos(src, ["demo_0"])))
    got = lerobot_observation(first.obs, ["gripper", "eef_pos"])
    assert set(got) == {"observation.state"} and got["observation.state"].dtype == np.float32
    assert got["observation.state"] == pytest.approx(np.array(d["observation.state"][:5]))

    env = CobaltEnv("lift")
    try:
        obs, _ = env.reset(seed=3)
        keys = ["robot0_eef_pos", "robot0_eef_quat", "robot0_gripper_qpos"]
        live = lerobot_observation({k: v[None] for k, v in obs.items()}, keys, ["object"])
        assert live["observation.state"].shape == (1, 9)
        assert live["observation.state"][0, :3] == pytest.approx(obs["robot0_eef_pos"], abs=1e-6)
        cube = env.data.body("cube").xpos  # the reset drew it; object's first three are its position
        assert live[ENVIRONMENT_STATE].shape == (1, obs["object"].size)
        assert live[ENVIRONMENT_STATE][0, :3] == pytest.approx(cube, abs=1e-5)
        with pytest.raises(KeyError, match="robot0_joint_torque"):
            lerobot_observation({k: v[None] for k, v in obs.items()}, ["robot0_joint_torque"])
        with pytest.raises(ValueError, match="different row counts"):
            lerobot_observation({"a": np.zeros((2, 3)), "b": np.zeros((3, 1))}, ["a", "b"])
    finally:
        env.close()
