"""A robot station in real headless Chromium: the HUD says why the arm is held and how to recover.

The arm is franky-sim (the libfranka protocol on loopback) driven by the real robot worker through
the real gateway, so every text comes from the worker's state (`hold`, `estop`, `fault`). The page
gets no peer connection here (an init script removes RTCPeerConnection), which is the case this
test is about: the operator's video never plays, the page reports `frame: -1` in every command, and
the station holds the arm for stale video although its camera runs. Then STOP and Reset, and an
injected reflex (franky-sim raises none of its own) with its recovery.
"""

from __future__ import annotations

import json
import os
import signal
import sys
from collections.abc import Iterator
from typing import Any

import pytest

from tests.browser.harness import CHROMIUM, FLAGS, chromium
from tests.conftest import RedisServer
from tests.integration.conftest import ROOT, Platform, make_platform

pytestmark = [pytest.mark.timeout(300), pytest.mark.flaky(reruns=2, reruns_delay=2)]
NO_VIDEO = "delete window.RTCPeerConnection;  // this operator's video never plays"
CONTROL = "document.getElementById('hud-control').textContent"


@pytest.fixture(scope="module")
def station(redis_server: RedisServer) -> Iterator[tuple[Platform, Any]]:
    pytest.importorskip("playwright")
    pytest.importorskip("franky_sim")
    chromium()
    from worker.robot.simulator import start_simulator

    sim, host = start_simulator()
    plat = make_platform(redis_server, COBALT_RECORD="0")
    try:
        argv = [sys.executable, "-m", "worker.robot", "--station", "franka", "--robot-host", host]
        argv += ["--camera", "synthetic", "--camera-size", "64x64"]
        env = {**plat.env, "COBALT_ROBOT_LIMITS": json.dumps({"stale_command_ms": 250.0})}
        plat.processes.spawn("worker robot", argv, env, cwd=ROOT)
        plat.wait_workers(1, task="franka", timeout=90)
        plat.start_gateway()
        yield plat, sim
    finally:
        plat.stop()
        sim.terminate()
        sim.wait(20)


def wait_control(page: Any, pattern: str, timeout_ms: int = 30_000) -> str:
    """The HUD's control line once it matches `pattern` (a JS regular expression)."""
    page.wait_for_function(f"/{pattern}/.test({CONTROL})", timeout=timeout_ms)
    return page.inner_text("#hud-control")


def test_the_hud_says_why_the_arm_is_held_and_how_to_recover(station: tuple[Platform, Any]) -> None:
    from playwright.sync_api import sync_playwright

    plat, sim = station
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, headless=True, args=FLAGS)
        try:
            page = browser.new_page()
            page.add_init_script(NO_VIDEO)
            page.goto(f"{plat.http_url}/?device=keyboard&task=franka")
            page.wait_for_function("window.cobalt.assigned && window.cobalt.lastState", timeout=30_000)
            assert page.is_visible("#estop-btn"), "a robot station shows the STOP button"
            text = wait_control(page, "^held: stale video")
            assert "your picture froze or has not started" in text
            assert page.evaluate("window.cobalt.lastState.hold") == "stale_video"
            assert "alert" in (page.get_attribute("#hud-control", "class") or "")

            page.click("#estop-btn")
            assert wait_control(page, "^STOPPED") == "STOPPED: press Reset to resume"
            page.click("#reset-btn")
            wait_control(page, "^held: stale video")  # the estop cleared; the video still does not play

            os.kill(sim.pid, signal.SIGUSR1)  # a reflex, the way a collision reports one
            assert wait_control(page, "^reflex: ") == "reflex: cartesian_reflex — press Reset"
            page.click("#reset-btn")
            wait_control(page, "^held: stale video")  # recovered; held only for the video again
            assert page.evaluate("window.cobalt.errors") == []
        finally:
            browser.close()
