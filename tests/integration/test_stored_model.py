"""A demo file carries its exact model: it replays anywhere, bit for bit, without the recording paths."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import h5py
import numpy as np
import pytest

from dataset.model import load_model, read_model
from dataset.robomimic import read_demos
from tests.sim_recording import record_episodes

ROOT = Path(__file__).resolve().parents[2]

# Replays in a fresh interpreter in which the robot's asset package (whose mesh files the recording's
# MJCF names by absolute path) cannot be imported or found: only the stored model can make this pass.
HIDDEN_ASSETS = textwrap.dedent(
    """
    import importlib.abc, sys
    class Hide(importlib.abc.MetaPathFinder):
        def find_spec(self, name, path=None, target=None):
            if name.split(".")[0] == "gymnasium_robotics":
                raise ModuleNotFoundError(name)
            return None
    sys.meta_path.insert(0, Hide())
    from cobalt.cli import main
    sys.exit(main(sys.argv[1:]))
    """
)


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory) -> Path:
    rec_dir = tmp_path_factory.mktemp("rec")
    record_episodes(rec_dir, n=2, steps=30)
    return rec_dir / "lift-test.hdf5"


def test_file_stores_the_exact_compiled_model_and_its_sources(recorded: Path) -> None:
    from worker.tasks import get_task

    with h5py.File(recorded, "r") as f:
        hashes = {f["data"][d].attrs["model_hash"] for d in f["data"]}
        assert len(hashes) == 1 and list(f["models"]) == list(hashes)  # stored once, named by hash
        stored = read_model(f, hashes.pop())
        assert json.loads(f["data"].attrs["env_args"])["type"] == 2  # the key robomimic's code reads
    expected = get_task("lift").build_model()
    model = load_model(stored.mjb)
    assert model.nq == expected.nq and model.nmesh == expected.nmesh
    assert np.array_equal(model.body_quat, expected.body_quat)  # full precision, unlike to_xml()
    assert np.array_equal(model.mesh_vert, expected.mesh_vert)
    assert stored.versions["mujoco"] and "<mujoco" in stored.mjcf
    assert any(name.endswith(".stl") for name in stored.assets)  # mesh hashes by file name


def test_copy_in_another_directory_replays_with_zero_divergence_without_asset_files(
    recorded: Path, tmp_path: Path
) -> None:
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    copy = elsewhere / "moved.hdf5"
    shutil.copyfile(recorded, copy)
    shutil.rmtree(recorded.parent / "journal")  # nothing of the recording side is left to read
    out = subprocess.run(
        [sys.executable, "-c", HIDDEN_ASSETS, "data", "replay", str(copy), "--tolerance", "0"],
        capture_output=True,
        text=True,
        cwd=elsewhere,
        timeout=180,
        env={"PYTHONPATH": str(ROOT), "MUJOCO_GL": "egl", "PATH": "/usr/bin:/bin", "HOME": str(tmp_path)},
    )
    assert out.returncode == 0, out.stdout + out.stderr
    assert "largest divergence 0 over 2 demos" in out.stdout, out.stdout


def test_replay_against_current_code_is_selectable(recorded: Path) -> None:
    out = subprocess.run(
        [sys.executable, "-m", "cobalt.cli", "data", "replay", str(recorded), "--model", "code"],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=180,
    )
    assert out.returncode == 0, out.stdout + out.stderr  # today's code builds the same physics


def test_targets_and_conventions_are_recorded(recorded: Path) -> None:
    from worker import actions
    from worker.tasks import get_task

    task = get_task("lift")
    max_step, max_turn = task.max_lin_speed * task.dt, task.max_ang_speed * task.dt
    for _, ep in read_demos(recorded):
        n = ep.num_samples
        assert ep.targets["pos"].shape == (n, 3) and ep.targets["quat"].shape == (n, 4)
        assert ep.targets["gripper"].shape == (n, 1)
        # robot0_eef_quat is xyzw: the Panda's TCP points down, so |x| ≈ 1 and w ≈ 0 at the start.
        assert abs(ep.obs["robot0_eef_quat"][0][0]) > 0.9 and abs(ep.obs["robot0_eef_quat"][0][3]) < 0.1
        # target-relative action: actions[t] is exactly the delta between consecutive commanded targets
        wxyz = ep.targets["quat"][:, [3, 0, 1, 2]]
        again = actions.encode_batch(
            ep.targets["pos"][:-1],
            wxyz[:-1],
            ep.targets["pos"][1:],
            wxyz[1:],
            ep.targets["gripper"][1:, 0],
            max_step,
            max_turn,
        )
        assert np.allclose(again, ep.actions[1:], atol=1e-9)
        # jitter on simulation time: the states' clock advances exactly one tick per step
        assert np.allclose(np.diff(ep.states[:, 0]), task.dt, atol=1e-9)
        assert np.isfinite(ep.metrics["jitter_trans_mps2"])
