"""The phone layout with live video, portrait and landscape: one screen, no scrolling, every control in
reach, the camera picker included (issue 20's phone-first layout, with issue 14's cameras).

Real headless Chromium in a mobile viewport with touch, through the real gateway and worker (WebRTC:
the test re-executes itself in a private network namespace, see test_web_client.py). What it asserts
is what a thumb would find: the page does not scroll, and the clutch, the gripper and the camera
buttons lie inside the screen and take a tap (tiling the cameras doubles the video's width).
COBALT_UPDATE_SCREENSHOT=1 rewrites docs/phone-portrait.png and docs/phone-landscape.png.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from tests.browser.harness import ROOT, chromium, in_netns
from tests.browser.test_cameras import _client, _served

VIEWS = {"portrait": (390, 844), "landscape": (844, 390)}


@pytest.mark.timeout(240)
def test_phone_layout_fits_one_screen_with_cameras(request: pytest.FixtureRequest, tmp_path: Path) -> None:
    pytest.importorskip("playwright")
    pytest.importorskip("aiortc")
    chromium()
    if in_netns(request, 230):
        return
    for name, (w, h) in VIEWS.items():
        with _client(
            request,
            tmp_path / name,
            "128",
            viewport={"width": w, "height": h},
            is_mobile=True,
            has_touch=True,
            device_scale_factor=2,
        ) as (plat, page):
            plat.start_worker("w1", 1)  # type: ignore[attr-defined]
            plat.wait_workers(1)  # type: ignore[attr-defined]
            _served(plat, "lift")
            page.goto(f"{plat.http_url}/?device=phone&task=lift")  # type: ignore[attr-defined]
            page.wait_for_function("document.getElementById('video').videoWidth > 0", timeout=20_000)  # type: ignore[attr-defined]
            page.wait_for_timeout(800)  # type: ignore[attr-defined]
            size = page.evaluate(  # type: ignore[attr-defined]
                "[document.scrollingElement.scrollHeight, document.scrollingElement.scrollWidth]"
            )
            assert size[0] <= h + 1 and size[1] <= w + 1, f"{name}: the page scrolls ({size} in {w}x{h})"
            for sel in ("#clutch-btn", "#grip-btn", "#cameras button[data-view=tile]", "#video"):
                box = page.locator(sel).bounding_box()  # type: ignore[attr-defined]
                assert box and box["x"] >= 0 and box["y"] >= 0, (name, sel, box)
                assert box["x"] + box["width"] <= w + 1 and box["y"] + box["height"] <= h + 1, (
                    name,
                    sel,
                    box,
                )
            assert page.locator("#clutch-btn").bounding_box()["height"] >= 44, "a thumb-sized clutch"  # type: ignore[attr-defined]
            shot = tmp_path / f"phone-{name}.png"
            page.screenshot(path=str(shot))  # type: ignore[attr-defined]
            page.tap("#cameras button[data-view=tile]")  # type: ignore[attr-defined]
            page.wait_for_function("document.getElementById('video').videoWidth === 256", timeout=10_000)  # type: ignore[attr-defined]
            assert page.evaluate("window.cobalt.errors") == []  # type: ignore[attr-defined]
            if os.environ.get("COBALT_UPDATE_SCREENSHOT") == "1":
                (ROOT / "docs" / f"phone-{name}.png").write_bytes(shot.read_bytes())
