"""`cobalt data render`: images from recorded states, one frame per step, equal to a fresh render."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import h5py
import mujoco
import numpy as np
import pytest

from dataset.model import load_model, read_model
from dataset.replay import set_sim_state
from tests.sim_recording import record_episodes

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def demo_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("render")
    record_episodes(d, n=2, steps=12)
    return d / "lift-test.hdf5"


def fresh_render(f: h5py.File, demo: str, camera: str, t: int, w: int, h: int) -> np.ndarray:
    g = f["data"][demo]
    model = load_model(read_model(f, g.attrs["model_hash"]).mjb)
    model.vis.global_.offwidth, model.vis.global_.offheight = max(w, 640), max(h, 480)
    data = mujoco.MjData(model)
    set_sim_state(model, data, g["states"][t])
    with mujoco.Renderer(model, h, w) as r:
        r.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = False  # the documented look: no shadows,
        r.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = False  # no reflections
        r.update_scene(data, camera=camera)
        return r.render().copy()


def test_render_cli_writes_aligned_frames_per_camera(demo_file: Path, tmp_path: Path) -> None:
    path = tmp_path / "copy.hdf5"
    shutil.copyfile(demo_file, path)
    # The Lift scene defines front, top and the wrist camera on the hand.
    out = subprocess.run(
        [
            sys.executable,
            "-m",
            "cobalt.cli",
            "data",
            "render",
            str(path),
            "--cameras",
            "front,wrist",
            "--size",
            "64x48",
            "--depth",
            "--processes",
            "2",
        ],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=300,
    )
    assert out.returncode == 0, out.stdout + out.stderr
    assert "24 frames over 2 demos" in out.stdout
    with h5py.File(path, "r") as f:
        for demo in ("demo_0", "demo_1"):
            g = f["data"][demo]
            n = int(g.attrs["num_samples"])
            for cam in ("front", "wrist"):
                img = g["obs"][f"{cam}_image"]
                assert img.shape == (n, 48, 64, 3) and img.dtype == np.uint8  # T frames, HxW as asked
                assert g["next_obs"][f"{cam}_image"].shape == img.shape
                assert np.array_equal(g["next_obs"][f"{cam}_image"][0], img[1])
                assert g["obs"][f"{cam}_depth"].shape == (n, 48, 64, 1)
                for t in (0, n // 2, n - 1):
                    assert np.array_equal(img[t], fresh_render(f, demo, cam, t, 64, 48)), (demo, cam, t)
            front = g["obs"]["front_image"][()]
            assert not np.array_equal(front[0], front[-1])  # the arm moved: frames follow the states
            assert g["obs"]["front_depth"][0].min() > 0.1  # metres from the camera


def test_unknown_camera_is_a_clear_error(demo_file: Path, tmp_path: Path) -> None:
    path = tmp_path / "copy.hdf5"
    shutil.copyfile(demo_file, path)
    out = subprocess.run(
        [sys.executable, "-m", "cobalt.cli", "data", "render", str(path), "--cameras", "nope"],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=120,
    )
    assert out.returncode == 2 and "camera(s) ['nope'] not in the model" in out.stderr, out.stderr


def test_lerobot_export_of_a_rendered_file_has_videos_environment_state_names_and_provenance(
    demo_file: Path, tmp_path: Path
) -> None:
    import json

    import av
    import pyarrow.parquet as pq

    path = tmp_path / "copy.hdf5"
    shutil.copyfile(demo_file, path)
    run = [sys.executable, "-m", "cobalt.cli", "data"]
    r = subprocess.run(
        [*run, "render", str(path), "--cameras", "front,wrist", "--size", "64x64", "--processes", "1"],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=300,
    )
    assert r.returncode == 0, r.stderr
    out = tmp_path / "lerobot"
    e = subprocess.run(
        [*run, "export", str(path), "--out", str(out)], capture_output=True, text=True, cwd=ROOT, timeout=300
    )
    assert e.returncode == 0, e.stdout + e.stderr
    info = json.loads((out / "meta" / "info.json").read_text())
    feats = info["features"]
    assert info["robot_type"] == "panda" and info["total_frames"] == 24
    for cam in ("front", "wrist"):
        assert feats[f"observation.images.{cam}"]["dtype"] == "video"
        (video,) = (out / "videos" / f"observation.images.{cam}").rglob("*.mp4")
        with av.open(str(video)) as c:
            assert sum(1 for _ in c.decode(video=0)) == 24  # one frame per recorded step
    env = feats["observation.environment_state"]
    assert env["shape"] == [7] and env["names"][:3] == ["object.cube_x", "object.cube_y", "object.cube_z"]
    assert feats["action"]["names"] == ["dx", "dy", "dz", "drx", "dry", "drz", "gripper"]
    assert "robot0_eef_quat.qw" in feats["observation.state"]["names"]
    assert not any(n.startswith("object") for n in feats["observation.state"]["names"])
    tasks = pq.read_table(out / "meta" / "tasks.parquet").to_pydict()
    assert tasks["task"] == ["Pick up the red cube and lift it at least 4 cm off the table."]
    eps = pq.read_table(next((out / "meta" / "episodes").rglob("*.parquet"))).to_pydict()
    assert eps["cobalt/demo"] == ["demo_0", "demo_1"] and eps["cobalt/source"] == [str(path)] * 2
    assert all(v > 0 for v in eps["cobalt/metric/path_length_m"])
