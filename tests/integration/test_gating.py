"""Task gating end to end: a scripted participant is refused `lift`, passes the evaluation, is admitted.

Real Redis, real gateway and workers (eval_position and lift), the participant a WebSocket client
driving the curriculum expert. The profile lives in Redis, so a restarted gateway still admits.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path

import pytest
import redis
from websockets.asyncio.client import connect

from gateway.auth import create_token
from protocol import profile
from protocol.keys import user_attempts, user_profile
from tests.conftest import RedisServer
from tests.integration.conftest import SECRET, Platform, make_platform
from worker.experts.ws import GatewayClient
from worker.tasks import get_task

pytestmark = pytest.mark.slow
MIN_SCORE = 50.0
USER = "participant-7"


@pytest.fixture(scope="module")
def gated(redis_server: RedisServer, tmp_path_factory: pytest.TempPathFactory) -> Iterator[Platform]:
    policy = Path(tmp_path_factory.mktemp("gating")) / "gating.toml"
    policy.write_text(f'[tasks.lift]\nrequires = [{{ task = "eval_position", min_score = {MIN_SCORE} }}]\n')
    plat = make_platform(redis_server, COBALT_RESET_SEED="0", COBALT_GATING_FILE=str(policy))
    plat.start_worker("w-eval", 1, task="eval_position")
    plat.start_worker("w-lift", 1, task="lift")
    plat.wait_workers(1, task="eval_position")
    plat.wait_workers(1, task="lift")
    plat.start_gateway(open_mode=False)
    yield plat
    plat.stop()


async def hello(plat: Platform) -> GatewayClient:
    token = create_token(SECRET, USER, ["*"], 3600, time.time())
    client = GatewayClient(await connect(plat.ws_url, compression=None, max_size=2**22, open_timeout=30))
    await client.send({"type": "hello", "token": token})
    await client.expect("welcome", 30)
    return client


async def join(client: GatewayClient, task: str) -> dict:
    """Join with the scripted device; the first `assigned` or `error` answer."""
    await client.send({"type": "join", "task": task, "region": "local", "device": "script"})
    while True:
        msg = await client.recv(60)
        if msg["type"] in ("assigned", "error"):
            if msg["type"] == "assigned":
                client.task_info = msg.get("task_info") or {}
            return msg


async def leave(client: GatewayClient) -> None:
    await client.send({"type": "leave"})
    while (await client.recv(30))["type"] != "left":
        pass


@pytest.mark.timeout(300)
async def test_refused_then_admitted_once_the_evaluation_is_passed(gated: Platform) -> None:
    task = get_task("eval_position")
    client = await hello(gated)
    try:
        refused = await join(client, "lift")
        assert refused["type"] == "error" and refused["code"] == "not_qualified"
        assert "eval_position" in refused["reason"] and "no attempt yet" in refused["reason"]

        # a poor attempt: the participant stops after 1.5 s (a target or none): still refused
        assert (await join(client, "eval_position"))["type"] == "assigned"
        poor = await client.episode(task.expert(seed=0), max_steps=30)
        assert poor.metrics["score"] < MIN_SCORE and poor.metrics["targets_reached"] < 5
        await leave(client)
        again = await join(client, "lift")
        assert (
            again["code"] == "not_qualified"
            and f"your best is {poor.metrics['score']:.0f}" in again["reason"]
        )

        # a full attempt scores, the profile records it, and lift admits
        assert (await join(client, "eval_position"))["type"] == "assigned"
        good = await client.episode(task.expert(seed=1), max_steps=900)
        assert good.success and good.metrics["targets_reached"] == 5
        assert good.metrics["score"] >= MIN_SCORE, good.metrics
        assert {"accuracy_mm", "precision_mm", "time_s"} <= set(good.metrics)
        await leave(client)
        admitted = await join(client, "lift")
        assert admitted["type"] == "assigned" and admitted["task"] == "lift"
        await leave(client)
    finally:
        await client.ws.close()

    entry = profile.decode_profile(redis.Redis.from_url(gated.redis_url).hgetall(user_profile(USER)))
    got = entry[("eval_position", "script")]
    assert got.attempts == 2 and got.best == pytest.approx(good.metrics["score"])
    assert got.last == pytest.approx(good.metrics["score"])
    # ... and the history beside it keeps both attempts in order (the study report's pre/post test)
    history = profile.decode_attempts(
        redis.Redis.from_url(gated.redis_url).lrange(user_attempts(USER), 0, -1)
    )
    assert [(a.task, a.device) for a in history] == [("eval_position", "script")] * 2
    assert [a.metrics["score"] for a in history] == pytest.approx(
        [poor.metrics["score"], good.metrics["score"]]
    )
    assert history[0].t <= history[1].t

    # the profile is in Redis, not the gateway: a restarted gateway admits the participant too
    gw = gated.procs["gateway"]
    gw.terminate()
    gw.wait(20)
    gated.start_gateway(open_mode=False)
    client = await hello(gated)
    try:
        assert (await join(client, "lift"))["type"] == "assigned"
    finally:
        await client.ws.close()


def test_the_scores_are_recorded_with_the_demos(gated: Platform) -> None:
    """Runs after the flow above (module order): the evaluation attempts are demos with their score."""
    import glob

    import h5py

    files = glob.glob(f"{gated.env['COBALT_DATA_DIR']}/eval_position-*.hdf5")
    assert files
    with h5py.File(files[0], "r") as f:
        demos = [f["data"][k] for k in f["data"]]
        scores = [d.attrs.get("metric_score") for d in demos]
        reached = [d.attrs.get("metric_targets_reached") for d in demos]
    assert len(demos) >= 2 and all(s is not None for s in scores), scores
    assert max(reached) == 5 and min(reached) < 5
