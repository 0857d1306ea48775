"""`cobalt robot` as a user runs it on the robot's host: embedded Redis, gateway, one robot worker,
here with franky-sim as the arm (`--robot-host sim`)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import urllib.request

import pytest

from protocol.local import free_port
from tests.integration.conftest import ROOT, Client, wait_for

pytestmark = pytest.mark.timeout(240)


async def test_cobalt_robot_runs_a_station_a_phone_can_drive(tmp_path: object) -> None:
    port = free_port()
    env = {**os.environ, "PYTHONPATH": ROOT}
    argv = [
        sys.executable,
        "-m",
        "cobalt.cli",
        "robot",
        "--robot-host",
        "sim",
        "--open",
        "--host",
        "127.0.0.1",
        "--port",
        str(port),
        "--camera",
        "synthetic",
        "--camera-size",
        "64x64",
        "--data-dir",
        str(tmp_path),
    ]
    proc = subprocess.Popen(
        argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env, cwd=ROOT
    )
    lines: list[str] = []

    def read() -> None:
        assert proc.stdout is not None
        lines.extend(proc.stdout)

    threading.Thread(target=read, daemon=True).start()
    try:
        wait_for(
            lambda: any("is up" in line for line in lines) or proc.poll() is not None, 150, "cobalt robot"
        )
        assert proc.poll() is None, "".join(lines)
        assert any("franky-sim is the arm" in line for line in lines)
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/healthz") as resp:
            assert json.loads(resp.read())["tasks"] == ["franka"]
        client = await Client.connect(f"ws://127.0.0.1:{port}/ws")
        await client.hello()
        assigned = await client.join(task="franka", device="phone")
        assert assigned["type"] == "assigned" and assigned["task_info"]["robot"] == "franka"
        await client.pose([0.0, 0.0, 0.0])
        state = await client.state_after(client.seq, timeout=30)
        assert state["robot"]["mode"] in ("idle", "move") and len(state["robot"]["q"]) == 7
        await client.close()
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
        assert proc.wait(60) == 0, "".join(lines)
    assert any("cobalt robot: stopped" in line for line in lines)
