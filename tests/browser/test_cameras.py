"""Live camera switching and tiling, and the task picker's thumbnails, in real headless Chromium
through the real gateway and worker (issue 14).

The worker renders the layout the operator picks into the session's one H.264 track (`view`,
docs/protocol.md); the test reads what the page's <video> shows (its size, and its pixels drawn to a
canvas): the wrist camera is another picture than the front one, and "front + wrist" is both side by
side at twice the width. A second test drives every task of the paper's suite in the client, tiled, and
keeps a screenshot of each (COBALT_UPDATE_SCREENSHOT=1 writes docs/web-tasks/<task>.png and grid.png).

WebRTC needs a private network namespace here (see test_web_client.py): each test re-executes itself
under `unshare`.
"""

from __future__ import annotations

import base64
import io
import json
import os
import signal
import subprocess
import time
import urllib.request
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest

from tests.browser.harness import ROOT, chromium, first_page, in_netns, persistent_context

SUITE = ("lift", "stack", "assembly", "mug_cleanup", "coffee", "pour", "cleanup", "kitchen")
DOCS = ROOT / "docs" / "web-tasks"

# The <video>'s current picture (drawn to a canvas, as the operator sees it): its width, height and
# RGBA bytes in base64. Bytes rather than a [height][width][rgb] array of numbers: Playwright takes
# seconds to serialize that for a 512 x 256 picture, and the pixels are the same.
FRAME = """() => { const v = document.getElementById('video');
  const c = Object.assign(document.createElement('canvas'), { width: v.videoWidth, height: v.videoHeight });
  const g = c.getContext('2d'); g.drawImage(v, 0, 0);
  const d = g.getImageData(0, 0, c.width, c.height).data; let s = '';
  for (let i = 0; i < d.length; i += 0x8000) s += String.fromCharCode.apply(null, d.subarray(i, i + 0x8000));
  return [c.width, c.height, btoa(s)]; }"""


@contextmanager
def _client(
    request: pytest.FixtureRequest, tmp_path: Path, video: str, **context: object
) -> Iterator[tuple[object, object]]:
    """A platform (gateway; workers started by the test) and a Chromium page on it (`context`: the
    browser context's options, e.g. a mobile viewport)."""
    from playwright.sync_api import sync_playwright

    from tests.integration.conftest import make_platform

    plat = make_platform(
        request.getfixturevalue("redis_server"),
        COBALT_ICE_LOOPBACK="1",
        COBALT_RECORD="0",
        COBALT_DATA_DIR=str(tmp_path),
        COBALT_VIDEO=video,
    )
    try:
        plat.start_gateway()
        with sync_playwright() as p:
            ctx = persistent_context(p, **{"viewport": {"width": 1000, "height": 640}, **context})
            try:
                yield plat, first_page(ctx)
            finally:
                ctx.close()
    finally:
        plat.stop()


def _served(plat: object, task: str) -> None:
    """Wait until the gateway's catalog lists the task (it re-reads Redis every 2 s): a page that
    connects before that is welcomed without it."""
    from tests.integration.conftest import wait_for

    def listed() -> bool:
        with urllib.request.urlopen(f"{plat.http_url}/tasks.json", timeout=2) as resp:  # type: ignore[attr-defined]
            return task in json.loads(resp.read())

    wait_for(listed, 10, f"{task} in the gateway's catalog")


def _join(page: object, plat: object, task: str) -> None:
    _served(plat, task)
    page.goto(f"{plat.http_url}/?device=keyboard&task={task}")  # type: ignore[attr-defined]
    page.wait_for_function("window.cobalt.assigned && window.cobalt.lastState", timeout=20_000)  # type: ignore[attr-defined]
    page.wait_for_function("document.getElementById('video').videoWidth > 0", timeout=20_000)  # type: ignore[attr-defined]


def _show(page: object, view: str, width: int) -> np.ndarray:
    """Click a camera button; wait until the video has the layout's width; its picture."""
    t0 = time.monotonic()
    page.click(f"#cameras button[data-view={view}]")  # type: ignore[attr-defined]
    page.wait_for_function(  # type: ignore[attr-defined]
        f"document.getElementById('video').videoWidth === {width}", timeout=10_000
    )
    print(f"view {view}: {width} px wide video {1000 * (time.monotonic() - t0):.0f} ms after the click")
    page.wait_for_timeout(600)  # type: ignore[attr-defined]  # a few frames of the new layout
    width, height, rgba = page.evaluate(FRAME)  # type: ignore[attr-defined]
    rgb = np.frombuffer(base64.b64decode(rgba), dtype=np.uint8).reshape(height, width, 4)[:, :, :3]
    return rgb.astype(float)


def _diff(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.abs(a - b).mean())


def test_operator_switches_and_tiles_cameras_live(request: pytest.FixtureRequest, tmp_path: Path) -> None:
    pytest.importorskip("playwright")
    pytest.importorskip("aiortc")
    chromium()
    if in_netns(request, 150):
        return
    with _client(request, tmp_path, "128") as (plat, page):
        plat.start_worker("w1", 1)  # type: ignore[attr-defined]
        plat.wait_workers(1)  # type: ignore[attr-defined]
        _served(plat, "lift")
        page.goto(f"{plat.http_url}/?device=keyboard")  # type: ignore[attr-defined]
        # the picker shows the task's picture, served by the gateway
        page.wait_for_function("document.getElementById('task-thumb').naturalWidth === 160", timeout=10_000)  # type: ignore[attr-defined]
        _join(page, plat, "lift")
        labels = page.locator("#cameras button").all_inner_texts()  # type: ignore[attr-defined]
        assert labels == ["front", "wrist", "front + wrist"], labels
        assert page.get_attribute("#cameras button.on", "data-view") == "front"  # type: ignore[attr-defined]
        front = _show(page, "front", 128)
        wrist = _show(page, "wrist", 128)
        assert _diff(front, wrist) > 10, "the wrist camera should show another picture than the front one"
        tiled = _show(page, "tile", 256)
        assert tiled.shape == (128, 256, 3)
        assert _diff(tiled[:, :128], front) < _diff(tiled[:, :128], wrist), "left half: the front camera"
        assert _diff(tiled[:, 128:], wrist) < _diff(tiled[:, 128:], front), "right half: the wrist camera"
        back = _show(page, "front", 128)
        assert _diff(back, front) < _diff(back, wrist)
        assert page.evaluate("window.cobalt.errors") == []  # type: ignore[attr-defined]
        stats = page.evaluate("window.cobalt.video.poll()")  # type: ignore[attr-defined]
        assert stats["framesDecoded"] > 20, stats


def _stop(proc: subprocess.Popen[bytes]) -> None:
    proc.send_signal(signal.SIGINT)
    try:
        proc.wait(15)
    except subprocess.TimeoutExpired:
        proc.kill()


@pytest.mark.timeout(420)  # eight workers in turn, each building its task's scene
def test_every_task_shows_front_and_wrist_in_the_client(
    request: pytest.FixtureRequest, tmp_path: Path
) -> None:
    """One worker per task in turn (the machine has 2 cores), the client tiled: both cameras live."""
    pytest.importorskip("playwright")
    pytest.importorskip("aiortc")
    chromium()
    if in_netns(request, 400):
        return
    shots: dict[str, bytes] = {}
    with _client(request, tmp_path, "256") as (plat, page):
        for i, task in enumerate(SUITE):
            worker = plat.start_worker(f"w{i}", 1, task=task)  # type: ignore[attr-defined]
            try:
                plat.wait_workers(1, task=task)  # type: ignore[attr-defined]
                _join(page, plat, task)
                tiled = _show(page, "tile", 512)
                assert _diff(tiled[:, :256], tiled[:, 256:]) > 10, f"{task}: front and wrist should differ"
                first_goal = page.evaluate("window.cobalt.assigned.task_info.subgoals[0]")  # type: ignore[attr-defined]
                assert first_goal in page.inner_text("#hud-goals"), task  # type: ignore[attr-defined]
                shots[task] = page.screenshot()  # type: ignore[attr-defined]
                (tmp_path / f"{task}.png").write_bytes(shots[task])
                page.click("#leave-btn")  # type: ignore[attr-defined]
                page.wait_for_function("window.cobalt.assigned === null", timeout=10_000)  # type: ignore[attr-defined]
            finally:
                _stop(worker)
    if os.environ.get("COBALT_UPDATE_SCREENSHOT") == "1":
        _write_docs(shots)


def _write_docs(shots: dict[str, bytes]) -> None:
    """docs/web-tasks/<task>.png (the client) and grid.png (their pictures, two per row)."""
    from PIL import Image

    DOCS.mkdir(parents=True, exist_ok=True)
    crops = []
    for task, png in shots.items():
        (DOCS / f"{task}.png").write_bytes(png)
        crops.append(Image.open(io.BytesIO(png)).convert("RGB"))
    w, h = crops[0].size
    grid = Image.new("RGB", (2 * w, ((len(crops) + 1) // 2) * h), (17, 20, 24))
    for i, im in enumerate(crops):
        grid.paste(im, ((i % 2) * w, (i // 2) * h))
    grid = grid.resize((grid.width // 2, grid.height // 2))
    grid.save(DOCS / "grid.png", optimize=True)
