"""The web client end to end in real headless Chromium (Debian's), driven by Playwright for Python.

Page loads -> joins -> receives and decodes H.264 over WebRTC (getStats framesDecoded rises) -> a
held W key moves the end effector forward -> the HUD shows the measured latencies -> the gateway
exports the client's latency reports. Screenshot: set COBALT_UPDATE_SCREENSHOT=1 to write
docs/screenshot.png (the README shows it); otherwise it goes to the test's tmp dir.

Network namespace: the test re-executes itself in a private one (tests/browser/harness.py says why
and how); the gateway gets COBALT_ICE_LOOPBACK=1.

Video: the worker is started with COBALT_VIDEO=128; if it publishes no frames (video not built
yet), tests/browser/synthetic_video.py publishes them under the same contract;
COBALT_TEST_SYNTHETIC_VIDEO=1 forces that (worker without video).
"""

from __future__ import annotations

import os
import re
import shutil
import time
import urllib.request
from pathlib import Path

import pytest
import redis

from protocol.keys import PoolKeys
from tests.browser.harness import ROOT, chromium, first_page, in_netns, persistent_context


def test_web_client_joins_sees_video_and_drives(request: pytest.FixtureRequest, tmp_path: Path) -> None:
    pytest.importorskip("playwright")
    pytest.importorskip("aiortc")
    chromium()
    if in_netns(request, 110):
        return
    _drive(request, tmp_path)


def _metric(url: str, pattern: str) -> float:
    with urllib.request.urlopen(url, timeout=2) as resp:
        text = resp.read().decode()
    m = re.search(pattern, text)
    return float(m.group(1)) if m else 0.0


def _settled(page: object, timeout: float = 8.0) -> list[float]:
    """The end effector's position once it stopped moving (a new episode starts with it settling)."""
    deadline = time.monotonic() + timeout
    last = page.evaluate("window.cobalt.lastState.ee.p")  # type: ignore[attr-defined]
    while time.monotonic() < deadline:
        time.sleep(0.3)
        now = page.evaluate("window.cobalt.lastState.ee.p")  # type: ignore[attr-defined]
        if max(abs(a - b) for a, b in zip(now, last, strict=True)) < 0.002:
            return now
        last = now
    raise AssertionError(f"the end effector never settled: {last}")


def _drive(request: pytest.FixtureRequest, tmp_path: Path) -> None:
    from playwright.sync_api import sync_playwright

    from tests.browser.synthetic_video import SyntheticVideo
    from tests.integration.conftest import make_platform, wait_for

    t_start = time.monotonic()
    plat = make_platform(
        request.getfixturevalue("redis_server"),
        COBALT_ICE_LOOPBACK="1",
        COBALT_RECORD="0",
        COBALT_DATA_DIR=str(tmp_path),
    )
    synthetic: SyntheticVideo | None = None
    try:
        force_synthetic = os.environ.get("COBALT_TEST_SYNTHETIC_VIDEO") == "1"
        plat.start_worker("w1", 1, extra_env={} if force_synthetic else {"COBALT_VIDEO": "128"})
        plat.wait_workers(1)
        plat.start_gateway()
        with sync_playwright() as p:
            ctx = persistent_context(p, viewport={"width": 900, "height": 760})
            try:
                page = first_page(ctx)
                console: list[str] = []
                page.on("console", lambda m: console.append(m.text))
                page.goto(f"{plat.http_url}/?device=keyboard")
                page.wait_for_selector("#task option[value=lift]", state="attached", timeout=10_000)
                # the picker shows the task's description and sub-goals (from /tasks.json)
                page.wait_for_function("/red cube/.test(document.getElementById('task-desc').textContent)")
                goals = page.locator("#task-goals li").all_inner_texts()
                assert goals == ["cube grasped", "cube lifted 4 cm"], goals
                t_join = time.monotonic()
                page.click("#join-btn")
                page.wait_for_function("window.cobalt.assigned !== null", timeout=10_000)
                assigned = page.evaluate("window.cobalt.assigned")
                session, worker = assigned["session"], assigned["worker"]
                pool = PoolKeys("lift", "local")
                r = redis.Redis.from_url(plat.redis_url)
                deadline = time.monotonic() + 2.0
                while time.monotonic() < deadline and not r.xlen(pool.frames(session)):
                    time.sleep(0.1)
                source = "worker"
                if not r.xlen(pool.frames(session)):
                    source = "synthetic (the worker published no frames)"
                    synthetic = SyntheticVideo(plat.redis_url, pool, session, worker).start()

                # video decodes
                page.wait_for_function(
                    "window.cobalt.video && window.cobalt.video.stats.firstFrameMs !== null", timeout=15_000
                )
                t_first = time.monotonic() - t_join
                page.wait_for_function("window.cobalt.video.stats.framesDecoded > 0", timeout=5_000)
                stats = page.evaluate("window.cobalt.video.poll()")
                assert stats["codec"] == "video/H264", stats
                decoded0, t0 = stats["framesDecoded"], time.monotonic()

                # a held W moves the end effector forward (+x), once the arm has settled at its start
                before = _settled(page)
                page.keyboard.down("KeyW")
                time.sleep(1.0)
                page.screenshot(path=str(tmp_path / "screenshot.png"))
                command = page.evaluate("window.cobalt.device.command()")
                page.keyboard.up("KeyW")
                time.sleep(0.3)
                after = page.evaluate("window.cobalt.lastState.ee.p")
                assert after[0] - before[0] > 0.03, f"W should move +x: {before} -> {after}"
                assert abs(after[1] - before[1]) < 0.02 and abs(after[2] - before[2]) < 0.02

                # the HUD shows both latencies; the gateway exports the client's reports
                page.wait_for_function(
                    "/\\d+ ms/.test(document.getElementById('hud-frame').textContent)"
                    " && /\\d+ ms/.test(document.getElementById('hud-rtt').textContent)",
                    timeout=5_000,
                )
                stats = page.evaluate("window.cobalt.video.poll()")
                fps = (stats["framesDecoded"] - decoded0) / (time.monotonic() - t0)
                lat = page.evaluate("window.cobalt.meter.summary()")
                hud = page.inner_text("#hud")
                assert "· cube grasped" in page.inner_text("#hud-goals"), hud  # the HUD's sub-goals, none yet
                metrics_url = f"{plat.http_url}/metrics"
                wait_for(
                    lambda: (
                        _metric(
                            metrics_url,
                            r'cobalt_gateway_latency_seconds_count\{[^}]*kind="frame"[^}]*\} (\S+)',
                        )
                        > 0
                    ),
                    5,
                    "a frame latency report in the gateway's metrics",
                )
                assert fps > 12, f"decoded {fps:.1f} fps"
                if os.environ.get("COBALT_UPDATE_SCREENSHOT") == "1":
                    shutil.copy(tmp_path / "screenshot.png", ROOT / "docs" / "screenshot.png")
                print(
                    f"\nvideo source: {source}; codec {stats['codec']}; first frame {t_first * 1000:.0f} ms "
                    f"after join ({stats['firstFrameMs']:.0f} ms after the offer); {fps:.1f} fps decoded; "
                    f"jitter buffer {stats['jitterMs'] or 0:.1f} ms; "
                    f"cmd->state p50 {lat['rtt_ms']:.0f} ms; cmd->frame p50 {lat['frame_ms']:.0f} ms; "
                    f"W sends {command}; total {time.monotonic() - t_start:.1f} s"
                    f"\nHUD: {' | '.join(hud.splitlines())}"
                )
                errors = page.evaluate("window.cobalt.errors")
                assert not errors, errors
            finally:
                ctx.close()
    finally:
        if synthetic is not None:
            synthetic.stop()
        plat.stop()
