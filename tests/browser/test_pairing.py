"""Two pages, one session: the first page shows a pairing code, link and QR code; a second page of
the same user opens the link and drives an arm; each page's HUD says which arm it drives.

Real headless Chromium through the real (token-checking) gateway, Redis and worker. The pages hold
the user's token in the URL fragment (`#token=`), as a join link carries it.
- lift (one arm, "main"): the second page takes the arm over; the first page's commands are then
  refused (`not_your_arm`); once the second page leaves, the first drives again.
- two_arm_lift ("right", "left"): the first page drives the right arm with its keyboard, the second
  page (paired for "left") the left arm; each moves only its own. VR: one page's IWER headset drives
  both arms with both controllers. These need the worker's per-arm commands (bimanual-sim).
"""

from __future__ import annotations

import os
import re
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from gateway.auth import create_token
from tests.browser.harness import ROOT, chromium
from tests.browser.test_devices import IWER, IWER_SETUP, settled, wait_hand


def _two_arm_worker() -> str | None:
    """Why the two-arm tests cannot run here (None: they can): the task and per-arm commands."""
    from worker.tasks import discover

    if "two_arm_lift" not in discover():
        return "no two_arm_lift task (bimanual-sim's two-arm tasks are not merged)"
    service = (ROOT / "worker" / "service.py").read_text()
    if not re.search(r"\.cmd\(\s*[^)]*,", service):
        return "the worker reads no per-arm command keys yet (bimanual-sim's per-arm worker commands)"
    return None


@pytest.fixture(scope="module")
def platform(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory) -> Iterator[object]:
    pytest.importorskip("playwright")
    chromium()
    from tests.integration.conftest import make_platform

    plat = make_platform(
        request.getfixturevalue("redis_server"),
        COBALT_RECORD="0",
        COBALT_DATA_DIR=str(tmp_path_factory.mktemp("pairing")),
        COBALT_MAX_SESSIONS_PER_USER="4",
    )
    try:
        plat.start_worker("w1", 2)
        if _two_arm_worker() is None:
            plat.start_worker("w2", 2, task="two_arm_lift")
            plat.wait_workers(1, task="two_arm_lift")
        plat.wait_workers(1)
        plat.start_gateway(open_mode=False)
        yield plat
    finally:
        plat.stop()


def token(user: str) -> str:
    from tests.integration.conftest import SECRET

    return create_token(SECRET, user, ["*"], 3600, time.time())


def first_page(ctx: object, platform: object, user: str, task: str, device: str = "keyboard") -> object:
    page = ctx.new_page()  # type: ignore[attr-defined]
    page.goto(f"{platform.http_url}/?device={device}&task={task}#token={token(user)}")  # type: ignore[attr-defined]
    page.wait_for_function("window.cobalt.assigned && window.cobalt.lastState", timeout=20_000)
    page.wait_for_function("/gripper/.test(document.getElementById('hud-hand').textContent)", timeout=5_000)
    return page


def pair_second_page(ctx: object, first: object, user: str, shot: Path | None = None) -> object:
    """Click "Pair a second device" on `first`, then open its link (as shown) on a new page."""
    first.click("#pair-btn")  # type: ignore[attr-defined]
    first.wait_for_selector("#pair-panel:not([hidden])", timeout=5_000)  # type: ignore[attr-defined]
    assert first.is_visible("#pair-qr"), "the pairing link must be shown as a QR code"  # type: ignore[attr-defined]
    assert first.evaluate("document.getElementById('pair-qr').naturalWidth") > 50  # type: ignore[attr-defined]
    if shot is not None:
        first.locator("#pair-panel").screenshot(path=str(shot))  # type: ignore[attr-defined]
    link = first.get_attribute("#pair-link", "href")  # type: ignore[attr-defined]
    code = first.inner_text("#pair-code")  # type: ignore[attr-defined]
    assert f"pair={code}" in link and "session=" in link
    second = ctx.new_page()  # type: ignore[attr-defined]
    second.goto(f"{link}&device=keyboard#token={token(user)}")
    second.wait_for_function("window.cobalt.pairedArm && window.cobalt.lastState", timeout=15_000)
    return second


def hold(page: object, key: str, seconds: float) -> None:
    page.bring_to_front()  # type: ignore[attr-defined]
    page.keyboard.down(key)  # type: ignore[attr-defined]
    time.sleep(seconds)
    page.keyboard.up(key)  # type: ignore[attr-defined]


def test_second_page_takes_over_the_one_arm_and_gives_it_back(
    browser: object, platform: object, tmp_path: Path
) -> None:
    """COBALT_UPDATE_SCREENSHOT=1 writes the pairing panel to docs/pairing.png (docs/devices.md)."""
    shot = (
        ROOT / "docs" / "pairing.png" if os.environ.get("COBALT_UPDATE_SCREENSHOT") else tmp_path / "pair.png"
    )
    ctx = browser.new_context()  # type: ignore[attr-defined]
    try:
        a = first_page(ctx, platform, "ada", "lift")
        assert a.is_visible("#pair-btn") and not a.is_visible("#hud-arm-row")  # one arm: no arm cell yet
        b = pair_second_page(ctx, a, "ada", shot)
        assert b.inner_text("#hud-arm") == "main (paired device)"
        a.wait_for_function("window.cobalt.arms && window.cobalt.arms.mine.length === 0", timeout=5_000)
        assert a.inner_text("#hud-arm").startswith("none: a paired device drives main")
        assert not b.is_visible("#pair-btn")  # a paired device pairs no others
        before = settled(b)
        hold(b, "KeyW", 1.5)  # the paired page drives: forward
        wait_hand(b, lambda p, g: p[0] - before[0] > 0.03, "the paired page's W should move the arm +x")
        wait_hand(a, lambda p, g: p[0] - before[0] > 0.03, "the first page sees the same arm move")
        hold(a, "KeyW", 0.5)  # the first page's commands are refused now
        a.wait_for_function("window.cobalt.errors.some((e) => e.code === 'not_your_arm')", timeout=5_000)
        b.click("#leave-btn")  # the paired page leaves: the arm comes back to the first page
        a.wait_for_function("window.cobalt.arms && window.cobalt.arms.mine[0] === 'main'", timeout=10_000)
        back = settled(a)
        hold(a, "KeyS", 1.5)
        wait_hand(a, lambda p, g: back[0] - p[0] > 0.03, "the first page drives again (S: -x)")
    finally:
        ctx.close()


def test_two_pages_drive_the_two_arms(browser: object, platform: object) -> None:
    why = _two_arm_worker()
    if why is not None:
        pytest.skip(why)
    ctx = browser.new_context()  # type: ignore[attr-defined]
    try:
        a = first_page(ctx, platform, "bea", "two_arm_lift")
        assert a.inner_text("#hud-arm") == "right + left"
        assert "left arm" in a.inner_text("#pair-btn")
        b = pair_second_page(ctx, a, "bea")
        assert b.inner_text("#hud-arm") == "left (paired device)"
        a.wait_for_function("window.cobalt.arms && window.cobalt.arms.paired[0] === 'left'", timeout=5_000)
        assert a.inner_text("#hud-arm") == "right · paired device: left"
        right0, left0 = arm_p(a, "right"), arm_p(a, "left")
        hold(a, "KeyQ", 1.5)  # the first page: its own arm (right) up
        wait_for(lambda: arm_p(a, "right")[2] - right0[2] > 0.03, "the right arm should rise")
        assert abs(arm_p(a, "left")[2] - left0[2]) < 0.01, "the left arm must not move with the right's keys"
        left1 = arm_p(b, "left")
        hold(b, "KeyW", 1.5)  # the second page: the left arm forward
        wait_for(lambda: arm_p(b, "left")[0] - left1[0] > 0.03, "the left arm should move +x")
        right1 = arm_p(b, "right")
        time.sleep(0.5)
        assert max(abs(x - y) for x, y in zip(arm_p(b, "right"), right1, strict=True)) < 0.01
    finally:
        ctx.close()


def test_one_headset_drives_both_arms_with_both_controllers(browser: object, platform: object) -> None:
    why = _two_arm_worker()
    if why is not None:
        pytest.skip(why)
    if not IWER.exists():
        pytest.skip("node_modules/iwer is missing: `make test` installs it (npm ci)")
    ctx = browser.new_context()  # type: ignore[attr-defined]
    ctx.add_init_script(path=str(IWER))
    ctx.add_init_script(IWER_SETUP)
    try:
        page = first_page(ctx, platform, "cyd", "two_arm_lift", device="vr")
        page.click("#xr-btn")
        page.wait_for_function("window.cobalt.xrSession", timeout=5_000)
        right0, left0 = arm_p(page, "right"), arm_p(page, "left")
        # squeeze the LEFT controller only and move it 8 cm forward: only the left arm follows
        page.evaluate("window.__iwer.controllers.left.updateButtonValue('squeeze', 1)")
        page.evaluate(move("left"))
        wait_for(
            lambda: arm_p(page, "left")[0] - left0[0] > 0.04, "the left controller should move the left arm"
        )
        assert max(abs(x - y) for x, y in zip(arm_p(page, "right"), right0, strict=True)) < 0.01
        page.evaluate("window.__iwer.controllers.left.updateButtonValue('squeeze', 0)")
        page.evaluate("window.__iwer.controllers.right.updateButtonValue('squeeze', 1)")
        page.evaluate(move("right"))
        wait_for(
            lambda: arm_p(page, "right")[0] - right0[0] > 0.04,
            "the right controller should move the right arm",
        )
        page.evaluate("window.__iwer.controllers.right.updateButtonValue('trigger', 1)")
        wait_for(
            lambda: page.evaluate("window.cobalt.lastState.arms.right.gripper") < 0.5,
            "right trigger closes right",
        )
        assert page.evaluate("window.cobalt.lastState.arms.left.gripper") > 0.5
        assert [e for e in page.evaluate("window.cobalt.errors")] == []
    finally:
        ctx.close()


def move(hand_name: str) -> str:
    return f"""() => new Promise((done) => {{ let i = 0; const c = window.__iwer.controllers.{hand_name};
               const t = setInterval(() => {{ c.position.z -= 0.005;
                 if (++i === 16) {{ clearInterval(t); done(); }} }}, 100); }})"""


def arm_p(page: object, arm: str) -> list[float]:
    """An arm's TCP position from the page's last state (`state.arms`)."""
    return page.evaluate(f"window.cobalt.lastState.arms['{arm}'].ee.p")  # type: ignore[attr-defined,no-any-return]


def wait_for(cond: object, what: str, timeout: float = 8.0) -> None:
    deadline = time.monotonic() + timeout
    while not cond():  # type: ignore[operator]
        if time.monotonic() > deadline:
            raise AssertionError(what)
        time.sleep(0.1)
