"""The headset's video panel and snap re-centre, in real headless Chromium with IWER's emulated Quest 3.

The worker's live H.264 (COBALT_VIDEO=128) arrives over WebRTC into the page's <video>; in the
immersive-vr session the client draws it as a texture on a quad in front of the operator
(js/xr/panel.js). IWER draws the session's WebGL layer into a canvas over the page, so a page
screenshot is the in-headset view (mono, 90° field of view). The test asserts what the operator would
see: the video in the middle of the view, gone when they turn their head 90° left, back in front of
them after re-centre (the controller's B button); and that after re-centring, moving the controller
the way they now face moves the arm forward (+x), not sideways; and that the thumbstick click steps
the camera layout (the page's buttons are out of sight in the headset) up to front + wrist tiled.

WebRTC needs a private network namespace here (see test_web_client.py): the test re-executes itself
under `unshare`. Screenshot: COBALT_UPDATE_SCREENSHOT=1 writes docs/vr-panel.png.
"""

from __future__ import annotations

import io
import math
import os
import shutil
import time
from pathlib import Path

import numpy as np
import pytest
import redis

from protocol.keys import PoolKeys
from tests.browser.harness import ROOT, chromium, first_page, in_netns, persistent_context
from tests.browser.test_devices import IWER, IWER_SETUP, hand, settled

BACKGROUND = np.array([18, 20, 26])  # the session's clear colour (0.07, 0.08, 0.1)
WAITING = np.array([46, 51, 61])  # the panel before its first video frame (0.18, 0.2, 0.24)


def test_vr_headset_shows_the_video_on_a_panel_and_recentres(
    request: pytest.FixtureRequest, tmp_path: Path
) -> None:
    pytest.importorskip("playwright")
    pytest.importorskip("aiortc")
    if not IWER.exists():
        pytest.skip("node_modules/iwer is missing: `make test` installs it (npm ci)")
    chromium()
    if in_netns(request, 150):
        return
    _headset(request, tmp_path)


def _centre(png: bytes, frac: float = 0.08) -> np.ndarray:
    """The view's centre patch (RGB, frac of the height on each side): what the operator looks at."""
    from PIL import Image

    img = np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(float)
    h, w, _ = img.shape
    r = int(h * frac)
    return img[h // 2 - r : h // 2 + r, w // 2 - r : w // 2 + r]


def _is(patch: np.ndarray, colour: np.ndarray) -> bool:
    return bool(np.abs(patch.reshape(-1, 3) - colour).max(axis=1).mean() < 6)  # most pixels that colour


def _headset(request: pytest.FixtureRequest, tmp_path: Path) -> None:
    from playwright.sync_api import sync_playwright

    from tests.browser.synthetic_video import SyntheticVideo
    from tests.integration.conftest import make_platform

    plat = make_platform(
        request.getfixturevalue("redis_server"),
        COBALT_ICE_LOOPBACK="1",
        COBALT_RECORD="0",
        COBALT_DATA_DIR=str(tmp_path),
    )
    synthetic: SyntheticVideo | None = None
    try:
        plat.start_worker("w1", 1, extra_env={"COBALT_VIDEO": "128"})
        plat.wait_workers(1)
        plat.start_gateway()
        with sync_playwright() as p:
            ctx = persistent_context(p, viewport={"width": 800, "height": 800})
            try:
                ctx.add_init_script(path=str(IWER))
                ctx.add_init_script(IWER_SETUP)
                page = first_page(ctx)
                page.goto(f"{plat.http_url}/?device=vr&task=lift")
                page.wait_for_function("window.cobalt.assigned && window.cobalt.lastState", timeout=15_000)
                assigned = page.evaluate("window.cobalt.assigned")
                pool = PoolKeys("lift", "local")
                r = redis.Redis.from_url(plat.redis_url)
                deadline = time.monotonic() + 3.0
                while time.monotonic() < deadline and not r.xlen(pool.frames(assigned["session"])):
                    time.sleep(0.1)
                if not r.xlen(pool.frames(assigned["session"])):  # no worker video: synthetic, same contract
                    synthetic = SyntheticVideo(
                        plat.redis_url, pool, assigned["session"], assigned["worker"]
                    ).start()
                page.wait_for_function("window.cobalt.video?.stats.firstFrameMs != null", timeout=20_000)
                assert not page.is_hidden("#recenter-btn"), "the VR client offers Re-centre"

                page.click("#xr-btn")
                page.wait_for_function("window.cobalt.xrSession && window.cobalt.xrPanel", timeout=5_000)
                page.wait_for_function("window.cobalt.xrPanel.frames > 10", timeout=10_000)  # video uploaded
                time.sleep(0.3)
                shot = page.screenshot()
                ahead = _centre(shot)
                assert not _is(ahead, BACKGROUND), "the panel should be in front of the operator"
                assert not _is(ahead, WAITING), "the panel should show the video, not the waiting card"
                assert ahead.std() > 3, "the panel should show a picture (the scene), not a flat colour"
                (tmp_path / "vr-panel.png").write_bytes(shot)
                if os.environ.get("COBALT_UPDATE_SCREENSHOT") == "1":
                    shutil.copy(tmp_path / "vr-panel.png", ROOT / "docs" / "vr-panel.png")

                # the operator turns 90° left: the panel stays where it was, off to the right
                turn = f"window.__iwer.quaternion.set(0, {math.sin(math.pi / 4)}, 0, {math.cos(math.pi / 4)})"
                page.evaluate(turn)
                time.sleep(0.4)
                assert _is(_centre(page.screenshot()), BACKGROUND), "turned away, the view should be empty"

                # B on the right controller: re-centre (the panel comes in front, facing -x is forward)
                right = "window.__iwer.controllers.right"
                page.evaluate(f"{right}.updateButtonValue('b-button', 1)")
                page.wait_for_function("window.cobalt.xrAnchor.count === 1", timeout=3_000)
                page.evaluate(f"{right}.updateButtonValue('b-button', 0)")
                time.sleep(0.4)
                back = _centre(page.screenshot())
                assert not _is(back, BACKGROUND) and back.std() > 3, "after re-centre the video is in front"

                # squeeze and move the controller 8 cm the way the operator faces now (-x in WebXR)
                before = settled(page)
                page.evaluate(f"{right}.updateButtonValue('squeeze', 1)")
                page.wait_for_function("window.cobalt.device.command().engaged === true", timeout=3_000)
                page.evaluate(
                    """() => new Promise((done) => { let i = 0; const c = window.__iwer.controllers.right;
                       const t = setInterval(() => { c.position.x -= 0.005;
                         if (++i === 16) { clearInterval(t); done(); } }, 100); })"""
                )
                deadline = time.monotonic() + 6
                while (moved := hand(page)[0])[0] - before[0] < 0.05 and time.monotonic() < deadline:
                    time.sleep(0.1)
                assert moved[0] - before[0] > 0.05, f"forward after re-centre is +x: {before} -> {moved}"
                assert abs(moved[1] - before[1]) < 0.02, f"and not sideways: {before} -> {moved}"
                # the thumbstick click steps the cameras: front -> wrist -> front + wrist (twice as wide)
                page.evaluate(f"{right}.updateButtonValue('squeeze', 0)")
                for _ in range(2):
                    page.evaluate(f"{right}.updateButtonValue('thumbstick', 1)")
                    time.sleep(0.2)
                    page.evaluate(f"{right}.updateButtonValue('thumbstick', 0)")
                    time.sleep(0.2)
                page.wait_for_function("document.getElementById('video').videoWidth === 256", timeout=10_000)
                assert page.get_attribute("#cameras button.on", "data-view") == "tile"
                page.wait_for_function("window.cobalt.xrPanel.frames > 0")
                time.sleep(0.5)
                wide = _centre(page.screenshot())
                assert not _is(wide, BACKGROUND) and wide.std() > 3, "the tiled video is on the panel"
                # re-centre while the grip is held is refused (it would jump the held arm)
                page.evaluate(f"{right}.updateButtonValue('squeeze', 1)")
                page.wait_for_function("window.cobalt.device.command().engaged === true", timeout=3_000)
                page.evaluate(f"{right}.updateButtonValue('b-button', 1)")
                page.wait_for_function("/release the grip/.test(document.getElementById('help').textContent)")
                assert page.evaluate("window.cobalt.xrAnchor.count") == 1
                assert page.evaluate("window.cobalt.errors") == []
            finally:
                ctx.close()
    finally:
        if synthetic is not None:
            synthetic.stop()
        plat.stop()
