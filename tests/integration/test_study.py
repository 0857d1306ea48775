"""Study mode end to end: real Redis, a real gateway with a study file, participants over WebSocket.

An enrolled participant gets the plan after `welcome`, answers NASA-TLX and Likert, and the answers
are in Redis (after a gateway restart too) before `survey_saved`; bad answers get `invalid_survey`
and the connection goes on. Then `cobalt study report` (a real process) reads the attempts and
surveys from Redis and finds the effect injected into synthetic participants, and none where none
was injected.
"""

from __future__ import annotations

import asyncio
import csv
import json
import os
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
import redis
from websockets.asyncio.client import connect

from gateway.auth import create_token
from protocol import survey
from protocol.keys import user_consent, user_surveys
from protocol.study import assign, load_study
from protocol.survey import TLX_SUBSCALES
from tests.conftest import RedisServer
from tests.integration.conftest import ROOT, SECRET, Platform, make_platform

pytestmark = pytest.mark.slow
PARTICIPANTS = [f"p{i:02d}" for i in range(16)]
STUDY = f"""
[study]
name = "itest"
seed = 5
devices = ["keyboard", "gamepad"]
participants = {json.dumps(PARTICIPANTS)}
eval_tasks = ["eval_position"]
repetitions = 3
consent = "Consent text."
[conditions.curriculum]
training = ["calib_position"]
[conditions.control]
[likert]
scale = 5
items = {{ easy = "It was easy." }}
"""


@pytest.fixture(scope="module")
def study_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = Path(tmp_path_factory.mktemp("study")) / "study.toml"
    path.write_text(STUDY)
    return path


@pytest.fixture(scope="module")
def platform(redis_server: RedisServer, study_file: Path) -> Iterator[Platform]:
    plat = make_platform(redis_server, COBALT_STUDY_FILE=str(study_file))
    plat.start_gateway(open_mode=False)
    yield plat
    plat.stop()


async def hello(plat: Platform, user: str) -> tuple:
    ws = await connect(plat.ws_url, compression=None, open_timeout=30)
    await ws.send(
        json.dumps({"type": "hello", "token": create_token(SECRET, user, ["*"], 3600, time.time())})
    )
    first = json.loads(await asyncio.wait_for(ws.recv(), 10))
    return ws, first


async def answer(ws: object, msg: dict) -> dict:
    await ws.send(json.dumps({"type": "survey", **msg}))  # type: ignore[attr-defined]
    return json.loads(await asyncio.wait_for(ws.recv(), 10))  # type: ignore[attr-defined]


async def test_participant_gets_the_plan_and_answers_are_stored(platform: Platform, study_file: Path) -> None:
    who = assign(load_study(study_file))["p03"]  # type: ignore[arg-type]
    ws, welcome = await hello(platform, "p03")
    try:
        assert welcome["type"] == "welcome"
        plan = json.loads(await asyncio.wait_for(ws.recv(), 10))
        assert plan["type"] == "study" and plan["condition"] == who.condition
        assert plan["devices"] == list(who.devices) and plan["consent"] == "Consent text."
        assert [s["phase"] for s in plan["steps"] if s["block"] == "b1"][:1] == ["pre"]
        assert plan["consented"] is False
        await ws.send(json.dumps({"type": "consent", "study": "itest"}))
        agreed = json.loads(await asyncio.wait_for(ws.recv(), 10))
        assert agreed == {"type": "consent_saved", "study": "itest"}
        dev = who.devices[0]

        tlx = {"kind": "nasa_tlx", "study": "itest", "block": "b1", "device": dev,
               "ratings": dict(zip(TLX_SUBSCALES, (70, 20, 40, 30, 60, 10), strict=True))}  # fmt: skip
        saved = await answer(ws, tlx)
        assert saved["type"] == "survey_saved" and saved["score"] == pytest.approx(230 / 6)
        bad = await answer(ws, {**tlx, "ratings": {"mental": 500}})
        assert bad["type"] == "error" and bad["code"] == "invalid_survey" and not bad["fatal"]
        assert "missing physical" in bad["reason"]
        lk = await answer(
            ws, {"kind": "likert", "study": "itest", "block": "b1", "device": dev, "answers": {"easy": 4}}
        )
        assert lk["type"] == "survey_saved" and lk["score"] == 4.0
    finally:
        await ws.close()

    r = redis.Redis.from_url(platform.redis_url)
    stored = survey.decode_all(r.lrange(user_surveys("p03"), 0, -1))
    assert [(s.kind, s.block, s.device, s.user) for s in stored] == [
        ("nasa_tlx", "b1", dev, "p03"),
        ("likert", "b1", dev, "p03"),
    ]  # the bad answer stored nothing

    # a restarted gateway still has them (they are in Redis) and still serves the plan
    gw = platform.procs["gateway"]
    gw.terminate()
    gw.wait(20)
    platform.start_gateway(open_mode=False)
    ws, _ = await hello(platform, "p03")
    try:
        again = json.loads(await asyncio.wait_for(ws.recv(), 10))
        assert again["type"] == "study" and again["consented"] is True  # the consent is the user's, in Redis
    finally:
        await ws.close()
    assert len(r.lrange(user_surveys("p03"), 0, -1)) == 2
    assert json.loads(r.hget(user_consent("p03"), "itest"))["text"] == "Consent text."

    # someone not enrolled gets no plan: the next message answers their ping
    ws, _ = await hello(platform, "visitor")
    try:
        await ws.send(json.dumps({"type": "ping", "t": 1.0}))
        assert json.loads(await asyncio.wait_for(ws.recv(), 10))["type"] == "pong"
    finally:
        await ws.close()


def cobalt(*args: str, env: dict[str, str]) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "cobalt.cli", *args], cwd=ROOT, env={**os.environ, **env},
        capture_output=True, text=True, timeout=120, check=False,
    )  # fmt: skip


@pytest.mark.parametrize(("effect", "significant"), [(0.3, True), (0.0, False)])
def test_report_from_redis_finds_an_injected_effect_and_no_null_one(
    redis_server: RedisServer, study_file: Path, tmp_path: Path, effect: float, significant: bool
) -> None:
    plat = make_platform(redis_server)  # a fresh database: these participants only
    env = {"COBALT_REDIS_URL": plat.redis_url}
    stored = cobalt(
        "study", "simulate", str(study_file), "--effect", str(effect), "--redis", plat.redis_url, env=env
    )
    assert stored.returncode == 0, stored.stderr
    out = tmp_path / "report"
    rep = cobalt("study", "report", str(study_file), "--out", str(out), env=env)
    assert rep.returncode == 0, rep.stderr
    md = (out / "report.md").read_text()
    row = next(line for line in md.splitlines() if "time gain is greater" in line)
    assert row.endswith("| yes |" if significant else "| no |"), md
    assert "welch_t" in row and "8 curriculum, 8 control" in md
    assert (out / "time.png").stat().st_size > 1000 and (out / "tlx.png").exists()
    perm = cobalt("study", "report", str(study_file), "--out", str(tmp_path / "perm"), "--no-scipy", env=env)
    assert perm.returncode == 0 and ("time_improvement" in perm.stdout)
    line = next(x for x in perm.stdout.splitlines() if x.startswith("time_improvement"))
    assert "(permutation)" in line and (" significant" in line) == significant


def test_a_malformed_study_stops_the_gateway_and_the_cli_with_the_reason(
    redis_server: RedisServer, tmp_path: Path
) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text(STUDY.replace("repetitions = 3", "repetitions = 0"))
    res = cobalt("study", "assign", str(bad), env={})
    assert res.returncode == 2 and "study.repetitions must be a positive integer" in res.stderr
    plat = make_platform(redis_server, COBALT_STUDY_FILE=str(bad))
    gw = subprocess.run(
        [sys.executable, "-m", "gateway", "--port", "1"], cwd=ROOT, env={**os.environ, **plat.env},
        capture_output=True, text=True, timeout=60, check=False,
    )  # fmt: skip
    assert gw.returncode != 0 and "study.repetitions must be a positive integer" in gw.stderr


@pytest.mark.parametrize(("device_effect", "significant"), [(0.3, True), (0.0, False)])
def test_report_from_the_recorded_demo_files_compares_the_devices(
    redis_server: RedisServer, study_file: Path, tmp_path: Path, device_effect: float, significant: bool
) -> None:
    """`cobalt study report --demos FILE`: the demos in a real robomimic file (written by the dataset's
    writer, as workers write them) are read back per participant, device and task; a device that is
    30 % slower for everyone is found by the paired comparison, one that is not is not."""
    from dataset.robomimic import DemoFileWriter, make_env_args
    from study.synthetic import demos
    from tests.unit.test_filtering_stats import synthetic_episode

    study = load_study(study_file)
    assert study is not None
    path = tmp_path / "lift.hdf5"
    writer = DemoFileWriter(path, make_env_args("lift"))
    for i, d in enumerate(demos(study, assign(study), seed=2, device_effect=device_effect)):
        ep = synthetic_episode(4, seed=i, success=d.success)
        ep.operator, ep.device, ep.task, ep.end_reason = d.participant, d.device, d.task, d.end_reason
        ep.metrics.update(d.metrics)
        writer.append_demo(ep)
    plat = make_platform(redis_server)
    env = {"COBALT_REDIS_URL": plat.redis_url}
    assert cobalt("study", "simulate", str(study_file), "--redis", plat.redis_url, env=env).returncode == 0
    out = tmp_path / "report"
    rep = cobalt("study", "report", str(study_file), "--out", str(out), "--demos", str(path), env=env)
    assert rep.returncode == 0, rep.stderr
    with (out / "device_tests.csv").open() as f:
        rows = {(r["task"], r["metric"]): r for r in csv.DictReader(f)}
    time_row = rows[("lift", "completion_time_s")]
    assert time_row["significant"] == str(significant) and time_row["method"] == "paired_t", time_row
    assert int(time_row["n_a"]) == len(study.participants)  # every participant, paired
    assert rows[("questionnaire", "nasa_tlx")]["alternative"] == "two-sided"
    md = (out / "demos.md").read_text()
    assert "| lift | keyboard | curriculum |" in md and "keyboard vs gamepad" in md
    assert (out / "demos.png").stat().st_size > 1000 and (out / "tlx_devices.png").exists()
    assert (out / "devices.csv").read_text().startswith("task,device,condition,participants,success")
