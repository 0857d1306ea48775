"""Scripted experts through the real gateway and worker (the client protocol, recording on)."""

from __future__ import annotations

import glob
import json
import urllib.request
from collections.abc import Iterator

import h5py
import numpy as np
import pytest

from tests.conftest import RedisServer
from tests.integration.conftest import Platform, make_platform, wait_for
from worker.experts.ws import GatewayClient
from worker.replay import Replayer
from worker.tasks import get_task

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def lift_platform(redis_server: RedisServer) -> Iterator[Platform]:
    plat = make_platform(redis_server)
    plat.start_worker("w", 1, task="lift")
    plat.wait_workers(1, task="lift")
    plat.start_gateway()
    yield plat
    plat.stop()


@pytest.mark.timeout(300)
async def test_lift_expert_succeeds_through_the_gateway_and_its_demos_replay(lift_platform: Platform) -> None:
    task = get_task("lift")
    client = await GatewayClient.open(lift_platform.ws_url, "lift")
    assert client.task_info["objects"] == ["cube"]
    assert client.task_info["subgoals"] == [g.name for g in task.subgoals]
    with urllib.request.urlopen(f"{lift_platform.http_url}/tasks.json", timeout=5) as resp:
        catalog = json.loads(resp.read())  # what the web client's task picker shows
    assert catalog["lift"]["description"] == task.description
    assert catalog["lift"]["subgoals"] == client.task_info["subgoals"]
    try:
        results = [await client.episode(task.expert(seed=s)) for s in range(20)]
    finally:
        await client.close()
    assert sum(r.success for r in results) >= 18, [(r.success, r.steps) for r in results]
    for r in results:  # the HUD's stage: starts at 0, never goes back, reaches every sub-goal
        assert r.stages[0] == 0 and r.stages == sorted(r.stages)
        if r.success:
            assert r.stages[-1] == len(task.subgoals)
    # the recorded demos re-simulate exactly, and record the stage per step
    path = f"{lift_platform.env['COBALT_DATA_DIR']}"
    wait_for(lambda: glob.glob(f"{path}/lift-*.hdf5"), 30, "the dataset file")
    names = [r.demo for r in results]  # episode_end comes after the demo is written
    replayer = Replayer("lift")
    try:
        with h5py.File(glob.glob(f"{path}/lift-*.hdf5")[0], "r") as f:
            assert all(n in f["data"] for n in names)
            for name in names[:3]:
                demo = f["data"][name]
                states, actions = demo["states"][()], demo["actions"][()]
                assert replayer.divergence(states, actions) == 0.0
                stage = demo["obs"]["subgoal_stage"][()]
                assert stage[0] == 0 and np.all(np.diff(stage) >= 0)
    finally:
        replayer.close()


def _health(plat: Platform) -> dict:
    with urllib.request.urlopen(f"{plat.http_url}/healthz", timeout=2) as resp:
        return json.loads(resp.read())


SUITE = ["stack", "cleanup", "mug_cleanup", "coffee", "pour", "assembly", "kitchen"]


@pytest.fixture(scope="module")
def suite_platform(redis_server: RedisServer) -> Iterator[Platform]:
    """A gateway alone; each test starts (and stops) the 1-slot worker of its task."""
    plat = make_platform(redis_server, COBALT_RESET_SEED="0")
    plat.start_gateway()
    yield plat
    plat.stop()


@pytest.mark.timeout(300)
@pytest.mark.parametrize("name", SUITE)
async def test_each_task_expert_succeeds_through_the_gateway(suite_platform: Platform, name: str) -> None:
    """One seeded episode per task end to end, which must succeed: the expert acts on the newest
    state it received (worker/experts/ws.py), so the wire's tick or two of latency does not matter
    (benchmarks/bench_experts.py runs 20 seeds per task this way); 20 seeds per task run in
    process in tests/unit/test_task_suite.py."""
    task = get_task(name)
    worker = suite_platform.start_worker(f"w-{name}", 1, task=name)
    try:
        suite_platform.wait_workers(1, task=name)
        wait_for(lambda: name in _health(suite_platform)["tasks"], 30, f"the catalog to list {name}")
        client = await GatewayClient.open(suite_platform.ws_url, name)
        try:
            assert client.task_info["subgoals"] == [g.name for g in task.subgoals]
            result = await client.episode(task.expert(seed=0), max_steps=1200)
        finally:
            await client.close()
        assert result.success, (result.steps, result.stages[-1:], result.reason)
        assert result.stages[0] == 0 and result.stages == sorted(result.stages)
        assert result.stages[-1] == len(task.subgoals)
    finally:
        worker.terminate()
        worker.wait(10)
