"""robomimic's own scripts on a file recorded through the real gateway and worker.

Runs where robomimic is installed (`pip install -e .[robomimic,test]`, e.g. the `.venv-rl` of
docs/policy.md); CI's default install has no torch, so there it is skipped with the reason, and
`benchmarks/bench_policy.py` covers the same path end to end.
"""

from __future__ import annotations

import asyncio
import json
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import h5py
import numpy as np
import pytest

pytest.importorskip("robomimic", reason="robomimic is an optional extra: pip install -e .[robomimic]")
from tests.conftest import RedisServer
from tests.integration.conftest import ROOT, Client, make_platform
from tests.integration.test_gym_replay import drive_grasp

pytestmark = [pytest.mark.slow, pytest.mark.timeout(900)]  # robomimic scripts start torch: slow here


def robomimic(*args: str, timeout: float = 300) -> subprocess.CompletedProcess[str]:
    """One of robomimic's scripts, unmodified, with our envs registered."""
    return subprocess.run(
        [sys.executable, "-m", "worker.robomimic_env", *args],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=timeout,
    )


@pytest.fixture(scope="module")
def recorded(redis_server: RedisServer, tmp_path_factory: pytest.TempPathFactory) -> Iterator[Path]:
    """Two demos recorded through the gateway and a worker."""
    out = tmp_path_factory.mktemp("robomimic")
    plat = make_platform(redis_server, COBALT_DATA_DIR=str(out), COBALT_RUN="rm")

    async def drive() -> None:
        c = await Client.joined(plat.ws_url)
        for _ in range(2):
            await drive_grasp(c, steps=30)
        await c.close()

    try:
        plat.start_basic(1)
        asyncio.run(drive())
    finally:
        plat.stop()
    yield out / "lift-rm.hdf5"


def test_robomimic_creates_our_env_from_the_files_env_args(recorded: Path) -> None:
    import robomimic.utils.env_utils as EnvUtils
    import robomimic.utils.file_utils as FileUtils

    from worker.robomimic_env import EnvCobalt, register

    register()
    meta = FileUtils.get_env_metadata_from_dataset(dataset_path=str(recorded))
    env = EnvUtils.create_env_from_metadata(env_meta=meta)
    assert isinstance(env, EnvCobalt) and env.action_dimension == 7
    legacy = {k: v for k, v in meta.items() if k != "type"} | {"env_type": 2}  # files before `type`
    assert isinstance(EnvUtils.create_env_from_metadata(env_meta=legacy), EnvCobalt)
    with h5py.File(recorded, "r") as f:
        states = f["data/demo_0/states"][()]
        obs0 = {k: f["data/demo_0/obs"][k][0] for k in f["data/demo_0/obs"]}
    env.reset()
    got = env.reset_to({"states": states[0]})
    for k, v in obs0.items():
        np.testing.assert_array_equal(got[k], v)
    np.testing.assert_array_equal(env.get_state()["states"], states[0])


def test_playback_dataset_replays_our_demos_without_divergence(recorded: Path, tmp_path: Path) -> None:
    video = tmp_path / "playback.mp4"
    res = robomimic(
        "playback_dataset",
        "--dataset",
        str(recorded),
        "--use-actions",
        "--render_image_names",
        "front",
        "--video_path",
        str(video),
        "--video_skip",
        "2",
    )
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    assert "diverged" not in res.stdout, res.stdout[-3000:]  # robomimic warns when a state differs
    assert video.stat().st_size > 1000


def test_dataset_states_to_obs_renders_our_cameras(recorded: Path) -> None:
    name = "lift-rm-img.hdf5"
    res = robomimic(
        "dataset_states_to_obs",
        "--dataset",
        str(recorded),
        "--output_name",
        name,
        "--camera_names",
        "front",
        "wrist",
        "--camera_height",
        "48",
        "--camera_width",
        "64",
        "--done_mode",
        "2",
    )
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    with h5py.File(recorded, "r") as src, h5py.File(recorded.parent / name, "r") as out:
        for demo in ("demo_0", "demo_1"):
            g, s = out["data"][demo], src["data"][demo]
            assert g["obs/front_image"].shape == (len(s["actions"]), 48, 64, 3)
            assert g["obs/wrist_image"].dtype == np.uint8 and g["obs/wrist_image"][()].std() > 1
            np.testing.assert_array_equal(g["obs/object"][()], s["obs/object"][()])
        env_args = json.loads(out["data"].attrs["env_args"])
    assert env_args["type"] == 2 and env_args["env_kwargs"]["camera_names"] == ["front", "wrist"]


@pytest.fixture(scope="module")
def trained(recorded: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, str]:
    """A tiny BC-RNN trained by robomimic's train.py on the recorded file, rollouts in our env on."""
    from robomimic.config import config_factory

    runs = tmp_path_factory.mktemp("runs")
    config = config_factory("bc")
    with config.values_unlocked():
        config.train.data = str(recorded)
        config.train.output_dir = str(runs)
        config.train.num_epochs = 2
        config.train.batch_size = 16
        config.train.seq_length = 5
        config.algo.rnn.enabled = True
        config.algo.rnn.horizon = 5
        config.algo.rnn.hidden_dim = 32
        config.experiment.name = "cobalt-test"
        config.experiment.epoch_every_n_steps = 5
        config.experiment.validate = False
        config.experiment.render_video = False
        config.experiment.rollout.enabled = True
        config.experiment.rollout.n = 2
        config.experiment.rollout.horizon = 15
        config.experiment.rollout.rate = 1
        config.experiment.save.enabled = True
        config.experiment.save.every_n_epochs = 2
        config.observation.modalities.obs.low_dim = [
            "robot0_eef_pos",
            "robot0_eef_quat",
            "robot0_gripper_qpos",
            "object",
        ]
    cfg = runs / "bc.json"
    cfg.write_text(config.dump())
    res = robomimic("train", "--config", str(cfg), timeout=600)
    assert res.returncode == 0, res.stdout[-4000:] + res.stderr[-4000:]
    ckpts = sorted(runs.rglob("*.pth"))
    assert ckpts, res.stdout[-2000:]
    return ckpts[-1], res.stdout


def test_train_with_rollouts_then_run_trained_agent(trained: tuple[Path, str]) -> None:
    ckpt, out = trained
    assert "Rollouts took" in out and '"Success_Rate"' in out, out[-3000:]  # train.py rolled out in our env
    res = robomimic(
        "run_trained_agent", "--agent", str(ckpt), "--n_rollouts", "2", "--horizon", "15", "--seed", "0"
    )
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    assert "Average Rollout Stats" in res.stdout and '"Success_Rate"' in res.stdout, res.stdout[-2000:]


def test_a_policy_drives_a_slot_through_the_gateway_and_is_recorded(
    trained: tuple[Path, str], redis_server: RedisServer, tmp_path: Path
) -> None:
    plat = make_platform(redis_server, COBALT_DATA_DIR=str(tmp_path), COBALT_RUN="policy")
    try:
        plat.start_basic(1)
        res = subprocess.run(
            [
                sys.executable,
                "-m",
                "cobalt.cli",
                "policy",
                "serve",
                str(trained[0]),
                "--task",
                "lift",
                "--url",
                plat.ws_url,
                "--episodes",
                "2",
                "--horizon",
                "20",
            ],
            capture_output=True,
            text=True,
            cwd=ROOT,
            timeout=300,
        )
    finally:
        plat.stop()
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    assert "episode 2/2" in res.stdout, res.stdout
    with h5py.File(tmp_path / "lift-policy.hdf5", "r") as f:
        demos = [f["data"][d] for d in f["data"]]
        driven = [g for g in demos if g.attrs["end_reason"] == "end"]
        assert len(driven) == 2 and all(g.attrs["device"] == "policy" for g in demos)
        for g in driven:  # recorded like any operator's demo: actions, states, metrics
            assert g.attrs["num_samples"] >= 15 and "metric_path_length_m" in g.attrs
            assert np.abs(g["actions"][()]).max() <= 1.0


def test_torch_threads_stay_capped_when_robomimic_asks_for_more() -> None:
    """robomimic's train.py sets 2 threads; COBALT_TORCH_THREADS=1 (what bench_policy passes) wins."""
    import torch

    from worker.robomimic_env import cap_torch_threads

    before, original = torch.get_num_threads(), torch.set_num_threads
    try:
        cap_torch_threads(1)
        torch.set_num_threads(2)  # train.py's call
        assert torch.get_num_threads() == 1
        cap_torch_threads(2)  # a second cap replaces the first, it does not stack
        torch.set_num_threads(4)
        assert torch.get_num_threads() == 2
        with pytest.raises(ValueError, match="COBALT_TORCH_THREADS"):
            cap_torch_threads(0)
    finally:
        torch.set_num_threads = original
        torch.set_num_threads(before)


def test_normalize_obs_takes_sequences_as_bc_rnn_trains_on_them() -> None:
    """robomimic 0.3.0's own normalize_obs refuses (10, D) sequences; register() installs ours."""
    import robomimic.utils.obs_utils as ObsUtils
    import torch

    from worker.robomimic_env import normalize_obs, register

    register()
    assert ObsUtils.normalize_obs is normalize_obs  # what robomimic's dataset and rollouts call
    stats = {"object": {"mean": np.array([[1.0, 2.0, 3.0]]), "std": np.array([[2.0, 4.0, 0.5]])}}
    seq = np.tile([3.0, 6.0, 3.5], (10, 1))  # a BC-RNN training sequence
    np.testing.assert_allclose(
        normalize_obs({"object": seq}, stats)["object"], np.tile([1.0, 1.0, 1.0], (10, 1))
    )
    one = normalize_obs({"object": np.array([1.0, 2.0, 3.0])}, stats)["object"]  # a rollout frame
    np.testing.assert_allclose(one, [0.0, 0.0, 0.0])
    batch = normalize_obs({"object": torch.ones(4, 10, 3)}, stats)["object"]
    assert batch.shape == (4, 10, 3) and torch.allclose(batch[0, 0], torch.tensor([0.0, -0.25, -4.0]))
    with pytest.raises(ValueError, match="does not end in"):
        normalize_obs({"object": np.zeros((10, 4))}, stats)
    extra = normalize_obs({"robot0_joint_pos": np.ones(7)}, stats)  # the env observes more than is trained
    np.testing.assert_array_equal(extra["robot0_joint_pos"], np.ones(7))


def test_bc_rnn_trains_on_observations_normalized_once(recorded: Path) -> None:
    """robomimic 0.3.0's train.py normalizes a batch in SequenceDataset and again before the model
    step (rollouts: once), so a policy trained with hdf5_normalize_obs saw other inputs than it gets
    in our env; with register() the batch the model trains on is (obs - mean) / std, once."""
    import robomimic.utils.train_utils as TrainUtils
    import torch
    from robomimic.algo import algo_factory
    from robomimic.config import config_factory
    from robomimic.utils import file_utils as FileUtils
    from robomimic.utils import obs_utils as ObsUtils
    from robomimic.utils.dataset import SequenceDataset

    from worker.robomimic_env import register

    register()
    keys = ["robot0_eef_pos", "object"]
    config = config_factory("bc")
    with config.values_unlocked():
        config.train.data = str(recorded)
        config.train.seq_length = 5
        config.algo.rnn.enabled = True
        config.algo.rnn.horizon = 5
        config.algo.rnn.hidden_dim = 8
        config.algo.gmm.enabled = False
        config.observation.modalities.obs.low_dim = keys
    ObsUtils.initialize_obs_utils_with_config(config)
    meta = FileUtils.get_shape_metadata_from_dataset(str(recorded), all_obs_keys=keys)

    def dataset(normalize: bool) -> SequenceDataset:
        return SequenceDataset(
            hdf5_path=str(recorded),
            obs_keys=keys,
            dataset_keys=["actions"],
            seq_length=5,
            hdf5_cache_mode="all",
            hdf5_normalize_obs=normalize,
        )

    normed, raw = dataset(True), dataset(False)
    stats = normed.get_obs_normalization_stats()
    model = algo_factory(
        "bc", config, obs_key_shapes=meta["all_shapes"], ac_dim=meta["ac_dim"], device=torch.device("cpu")
    )
    seen = []
    train_on_batch = model.train_on_batch
    model.train_on_batch = lambda batch, *a, **kw: seen.append(batch) or train_on_batch(batch, *a, **kw)
    loader = torch.utils.data.DataLoader(normed, batch_size=1, shuffle=False)
    TrainUtils.run_epoch(model, loader, epoch=1, num_steps=1, obs_normalization_stats=stats)  # as train.py
    got = seen[0]["obs"]["object"][0].numpy()
    want = (raw[0]["obs"]["object"] - stats["object"]["mean"][0]) / stats["object"]["std"][0]
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-5)
