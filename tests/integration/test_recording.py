"""Demonstrations recorded through the real gateway and worker: layout, replay, filter, stats, crash."""

from __future__ import annotations

import asyncio
import json
import signal
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np

from tests.conftest import RedisServer
from tests.integration.conftest import ROOT, Client, make_platform, wait_for


def cobalt(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "cobalt.cli", *args], capture_output=True, text=True, cwd=ROOT, timeout=120
    )


async def scripted_episode(c: Client, offset: list[float], steps: int, finish: dict) -> dict:
    """Engage, move the device along `offset`, close the gripper half way, then end or reset."""
    for k in range(steps):
        await c.pose([x * k / steps for x in offset])
        if k == steps // 2:
            await c.send({"type": "gripper", "closed": True})
        await asyncio.sleep(0.05)
    await c.state_after(c.seq)
    await c.pose([x * (steps - 1) / steps for x in offset], engaged=False)  # release the clutch
    await c.send(finish)
    return await c.expect("episode_end", timeout=15)


async def test_three_episodes_become_robomimic_demos_that_replay_exactly(
    redis_server: RedisServer, tmp_path: Path
) -> None:
    plat = make_platform(redis_server, COBALT_DATA_DIR=str(tmp_path), COBALT_RUN="test")
    try:
        plat.start_basic(2)
        c = await Client.joined(plat.ws_url, device="phone")
        ends = [
            await scripted_episode(c, [0.06, 0.0, -0.05], 30, {"type": "end", "success": True}),
            await scripted_episode(c, [0.0, 0.08, 0.0], 20, {"type": "reset"}),
            await scripted_episode(c, [-0.05, -0.03, 0.04], 40, {"type": "end"}),
        ]
        assert [e["reason"] for e in ends] == ["end", "reset", "end"]
        assert all(e["kept"] for e in ends), ends  # each moved the arm
        assert ends[0]["metrics"]["path_length_m"] > 0.03  # live metrics shown to the operator
        await c.send({"type": "leave"})
        await c.close()
    finally:
        plat.stop()

    path = tmp_path / "lift-test.hdf5"
    with h5py.File(path, "r") as f:
        data = f["data"]
        env_args = json.loads(data.attrs["env_args"])
        assert env_args["env_name"] == "lift" and "env_kwargs" in env_args and env_args["type"] == 2
        assert env_args["env_kwargs"]["engine"] == "mujoco"  # replay uses the engine that recorded
        demos = sorted(data.keys())
        # The three driven episodes; the idle one that `leave` closed is no demo (dataset/keep.py).
        assert demos == ["demo_0", "demo_1", "demo_2"]
        total = 0
        for name in demos:
            g = data[name]
            n = int(g.attrs["num_samples"])
            total += n
            assert g["actions"].shape == (n, 7) and g["states"].shape[0] == n
            assert g["rewards"].shape == (n,) and g["dones"].shape == (n,) and g["dones"][-1] == 1
            assert set(g["obs"].keys()) == set(g["next_obs"].keys()) >= {"robot0_eef_pos", "object"}
            assert "<mujoco" in g.attrs["model_file"]
            assert g.attrs["operator"].startswith("guest-") and g.attrs["device"] == "phone"
            assert np.all(np.abs(g["actions"][()]) <= 1.0)
            ts = g["timestamps"]
            assert np.all(np.diff(ts["worker_applied"][()]) > 0)
        assert int(data.attrs["total"]) == total
        assert [data[d].attrs["end_reason"] for d in demos[:3]] == ["end", "reset", "end"]
        assert data["demo_0"].attrs["metric_operator_success"] == 1.0
        steps = [int(data[d].attrs["num_samples"]) for d in demos[:3]]
    assert steps[0] >= 30 and steps[1] >= 20 and steps[2] >= 40

    replay = cobalt("data", "replay", str(path))
    assert replay.returncode == 0, replay.stdout + replay.stderr
    assert "largest divergence 0 " in replay.stdout, replay.stdout

    flt = cobalt("data", "filter", str(path), "--key", "short", "--rule", "path_length_m<=p50")
    assert flt.returncode == 0, flt.stderr
    with h5py.File(path, "r") as f:
        lengths = {d: f["data"][d].attrs["metric_path_length_m"] for d in f["data"]}
        kept = sorted(n.decode() for n in f["mask/short"][()])
    threshold = float(np.percentile(list(lengths.values()), 50))
    assert kept == sorted(d for d, v in lengths.items() if v <= threshold)

    st = cobalt("data", "stats", str(path), "--json", "--plot", str(tmp_path / "m.png"))
    assert st.returncode == 0, st.stderr
    table = json.loads(st.stdout.split("\nmetric distributions")[0])
    lift = next(r for r in table["task"] if r["task"] == "lift")
    assert lift["demos"] == len(demos)
    assert (tmp_path / "m.png").stat().st_size > 1000


async def test_sigkill_mid_episode_keeps_every_acknowledged_step(
    redis_server: RedisServer, tmp_path: Path
) -> None:
    plat = make_platform(redis_server, COBALT_DATA_DIR=str(tmp_path), COBALT_RUN="crash")
    try:
        worker = plat.start_basic(2)
        c = await Client.joined(plat.ws_url)
        for k in range(30):
            await c.pose([0.002 * k, 0.0, 0.0])
            await asyncio.sleep(0.05)
        last = await c.state_after(c.seq)
        acknowledged = last["step"]  # steps of this episode the client has seen
        worker.send_signal(signal.SIGKILL)
        worker.wait(10)
        assert list((tmp_path / "journal").glob("*.journal")), "the journal must survive the crash"
        plat.start_worker("w2", 2)  # the next start finalizes what the dead worker left
        wait_for(
            lambda: (
                not list((tmp_path / "journal").glob("*.journal")) and (tmp_path / "lift-crash.hdf5").exists()
            ),
            60,
            "journal finalized",
        )
        await c.close()
    finally:
        plat.stop()
    with h5py.File(tmp_path / "lift-crash.hdf5", "r") as f:
        demos = [f["data"][d] for d in f["data"]]
        crashed = [g for g in demos if g.attrs["interrupted"]]
        assert len(crashed) == 1
        assert int(crashed[0].attrs["num_samples"]) >= acknowledged
