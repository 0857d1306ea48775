"""Every device moves the arm, in real headless Chromium through the real gateway and worker.

Each test joins `lift` with one device, feeds that device's real browser API from the test, and
asserts on the HUD's "hand" cell (the end-effector position and gripper opening the worker reports):
- VR: IWER (Meta's Immersive Web Emulation Runtime, npm `iwer`, MIT licence, installed by `make test`
  through package.json into node_modules/; injected from there, no CDN) emulates a Quest 3 and its
  controllers; the test scripts the right controller's pose, squeeze (clutch) and trigger (gripper).
- Phone (iOS path): a mobile viewport with touch; CDP `DeviceOrientation.setDeviceOrientationOverride`
  gives the orientation and CDP touch events hold the clutch and drag the translation pad.
- Phone (Android path): IWER's Quest 3 in immersive-ar (IWER has no phone profile), mobile viewport.
- Gamepad: a SHIM of `navigator.getGamepads()` from an init script (headless Chromium has no pads).
- SpaceMouse: recorded WebHID input report bytes replayed into the page's parser (app.device.handle)
  exactly as the `inputreport` listener passes them; there is no HID device to open here.
No video is needed: the page's HUD state comes over the WebSocket.
"""

from __future__ import annotations

import re
import time
from collections.abc import Iterator

import pytest

from tests.browser.harness import ROOT, chromium

IWER = ROOT / "node_modules" / "iwer" / "build" / "iwer.min.js"
HAND = re.compile(r"x (\S+) y (\S+) z (\S+) m · gripper (\d+)% open")


@pytest.fixture(scope="module")
def platform(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory) -> Iterator[object]:
    pytest.importorskip("playwright")
    chromium()
    from tests.integration.conftest import make_platform

    plat = make_platform(
        request.getfixturevalue("redis_server"),
        COBALT_RECORD="0",
        COBALT_DATA_DIR=str(tmp_path_factory.mktemp("devices")),
    )
    try:
        plat.start_worker("w1", 2)
        plat.wait_workers(1)
        plat.start_gateway()
        yield plat
    finally:
        plat.stop()


def hand(page: object) -> tuple[list[float], int]:
    """The HUD's hand cell: end-effector position (m) and gripper opening (%)."""
    text = page.inner_text("#hud-hand")  # type: ignore[attr-defined]
    m = HAND.search(text)
    assert m, f"the HUD shows no hand state: {text!r}"
    return [float(m.group(i)) for i in (1, 2, 3)], int(m.group(4))


def settled(page: object, timeout: float = 10.0) -> list[float]:
    """The HUD's position once it stopped changing (a new episode starts with the arm settling)."""
    deadline = time.monotonic() + timeout
    last, _ = hand(page)
    while time.monotonic() < deadline:
        time.sleep(0.4)
        now, _ = hand(page)
        if max(abs(a - b) for a, b in zip(now, last, strict=True)) < 0.002:
            return now
        last = now
    raise AssertionError(f"the end effector never settled: {last}")


def join(ctx: object, platform: object, device: str) -> object:
    page = ctx.new_page()  # type: ignore[attr-defined]
    page.goto(f"{platform.http_url}/?device={device}&task=lift")  # type: ignore[attr-defined]
    page.wait_for_function("window.cobalt.assigned && window.cobalt.lastState", timeout=15_000)
    page.wait_for_function("/gripper/.test(document.getElementById('hud-hand').textContent)", timeout=5_000)
    return page


def wait_hand(page: object, pred: object, what: str, timeout: float = 6.0) -> list[float]:
    deadline = time.monotonic() + timeout
    while True:
        p, g = hand(page)
        if pred(p, g):  # type: ignore[operator]
            return p
        if time.monotonic() > deadline:
            raise AssertionError(f"{what}: HUD shows {p}, gripper {g}%")
        time.sleep(0.1)


def no_errors(page: object) -> None:
    assert page.evaluate("window.cobalt.errors") == []  # type: ignore[attr-defined]
    assert "CUT OFF" not in page.inner_text("#hud-control")  # type: ignore[attr-defined]


GAMEPAD_SHIM = """
// A SHIM, not a gamepad: headless Chromium has none, so navigator.getGamepads() returns one
// standard-mapping pad whose axes and buttons the test sets through window.__pad.
window.__pad = { id: "Xbox 360 Controller (STANDARD GAMEPAD)", index: 0, connected: true,
  mapping: "standard", timestamp: 0, axes: [0, 0, 0, 0],
  buttons: Array.from({ length: 17 }, () => ({ pressed: false, value: 0 })) };
navigator.getGamepads = () => [window.__pad, null, null, null];
"""


def test_gamepad_shim_moves_the_arm_and_a_closes_the_gripper(browser: object, platform: object) -> None:
    ctx = browser.new_context()  # type: ignore[attr-defined]
    ctx.add_init_script(GAMEPAD_SHIM)
    try:
        page = join(ctx, platform, "gamepad")
        before = settled(page)
        page.evaluate("window.__pad.axes[1] = -1")  # left stick pushed forward: +x
        wait_hand(page, lambda p, g: p[0] - before[0] > 0.03, "the stick should move the hand forward (+x)")
        page.evaluate("window.__pad.axes[1] = 0; window.__pad.buttons[0] = {pressed: true, value: 1}")
        wait_hand(page, lambda p, g: g < 50, "A should close the gripper")
        after, _ = hand(page)
        assert abs(after[1] - before[1]) < 0.02 and abs(after[2] - before[2]) < 0.02, (before, after)
        assert page.inner_text("#hud-control") == "ok"
        no_errors(page)
    finally:
        ctx.close()


def _report(*values: int) -> list[int]:
    """Little-endian int16 values as HID report bytes, as a SpaceMouse sends them."""
    return list(b"".join(v.to_bytes(2, "little", signed=True) for v in values))


# Recorded report shapes of a SpaceMouse Compact (report id 1: tx ty tz; 2: rx ry rz; 3: buttons):
# the cap pushed away from the operator (device -y), then released, then the left button.
SPACEMOUSE_PUSH = [(1, _report(3, -262, 11)), (2, _report(-4, 2, 1))]
SPACEMOUSE_RELEASE = [(1, _report(0, 0, 0)), (2, _report(0, 0, 0))]
SPACEMOUSE_LEFT_BUTTON = [(3, [1, 0]), (3, [0, 0])]


def _replay(page: object, reports: list[tuple[int, list[int]]]) -> None:
    for rid, data in reports:
        page.evaluate(  # type: ignore[attr-defined]
            "([rid, bytes]) => window.cobalt.onHidReport(rid, new DataView(new Uint8Array(bytes).buffer))",
            [rid, data],
        )


def test_replayed_spacemouse_reports_move_the_arm(browser: object, platform: object) -> None:
    ctx = browser.new_context()  # type: ignore[attr-defined]
    try:
        page = join(ctx, platform, "spacemouse")
        before = settled(page)
        _replay(page, SPACEMOUSE_PUSH)
        wait_hand(page, lambda p, g: p[0] - before[0] > 0.03, "pushing the cap away should move the hand +x")
        _replay(page, SPACEMOUSE_RELEASE + SPACEMOUSE_LEFT_BUTTON)
        wait_hand(page, lambda p, g: g < 50, "the left button should close the gripper")
        no_errors(page)
    finally:
        ctx.close()


def _touch(cdp: object, kind: str, points: list[tuple[float, float, int]]) -> None:
    cdp.send(  # type: ignore[attr-defined]
        "Input.dispatchTouchEvent",
        {"type": kind, "touchPoints": [{"x": x, "y": y, "id": i} for x, y, i in points]},
    )


def _centre(page: object, selector: str) -> tuple[float, float]:
    box = page.locator(selector).bounding_box()  # type: ignore[attr-defined]
    return box["x"] + box["width"] / 2, box["y"] + box["height"] / 2


def test_phone_orientation_and_touch_move_the_arm_as_on_ios(browser: object, platform: object) -> None:
    ctx = browser.new_context(  # type: ignore[attr-defined]
        viewport={"width": 390, "height": 844}, is_mobile=True, has_touch=True, device_scale_factor=2
    )
    try:
        page = join(ctx, platform, "phone")
        cdp = ctx.new_cdp_session(page)
        cdp.send("DeviceOrientation.setDeviceOrientationOverride", {"alpha": 10, "beta": 60, "gamma": 0})
        page.tap("#align-btn")  # one-tap align: the heading now (alpha 10) is forward; enables motion
        page.wait_for_function("window.cobalt.orientationOn", timeout=3_000)
        before = settled(page)
        cx, cy = _centre(page, "#clutch-btn")
        px, py = _centre(page, "#pad-xy")
        _touch(cdp, "touchStart", [(cx, cy, 0)])  # hold the clutch ...
        page.wait_for_function(
            "window.cobalt.orientationOn && window.cobalt.device.command()?.engaged", timeout=3_000
        )
        _touch(cdp, "touchStart", [(cx, cy, 0), (px, py, 1)])  # ... and drag the pad up: forward
        for i in range(1, 21):
            _touch(cdp, "touchMove", [(cx, cy, 0), (px, py - 6 * i, 1)])
            time.sleep(0.05)
        wait_hand(page, lambda p, g: p[0] - before[0] > 0.03, "dragging the pad up should move the hand +x")
        # still engaged: tilting the phone (gamma 0 -> 25 degrees over 1 s, as a hand turns it; one jump
        # would trip the safety cut-off) turns the hand
        q0 = page.evaluate("window.cobalt.lastState.ee.q")
        for gamma in range(2, 26, 2):
            cdp.send(
                "DeviceOrientation.setDeviceOrientationOverride", {"alpha": 10, "beta": 60, "gamma": gamma}
            )
            time.sleep(0.08)
        page.wait_for_function(
            """(q0) => { const q = window.cobalt.lastState.ee.q;
               const dot = Math.abs(q.reduce((s, c, i) => s + c * q0[i], 0));
               return 2 * Math.acos(Math.min(1, dot)) > 0.25; }""",
            arg=q0,
            timeout=6_000,
        )
        _touch(cdp, "touchEnd", [])  # both fingers up: the clutch is released
        page.wait_for_function("window.cobalt.device.command().engaged === false", timeout=3_000)
        moved, _ = hand(page)
        # released clutch: dragging again does not move the arm
        _touch(cdp, "touchStart", [(px, py, 1)])
        for i in range(1, 11):
            _touch(cdp, "touchMove", [(px, py - 6 * i, 1)])
        _touch(cdp, "touchEnd", [])
        time.sleep(0.8)
        held, _ = hand(page)
        assert abs(held[0] - moved[0]) < 0.01, (
            f"the arm must hold while the clutch is released: {moved} -> {held}"
        )
        page.tap("#grip-btn")
        wait_hand(page, lambda p, g: g < 50, "the gripper button should close the gripper")
        no_errors(page)
    finally:
        ctx.close()


# the right controller 8 cm forward (-z in WebXR) over 1.6 s, as a hand moves it
MOVE_FORWARD = """() => new Promise((done) => { let i = 0; const c = window.__iwer.controllers.right;
               const t = setInterval(() => { c.position.z -= 0.005;
                 if (++i === 16) { clearInterval(t); done(); } }, 100); })"""

IWER_SETUP = """
window.__iwer = new IWER.XRDevice(IWER.metaQuest3);
window.__iwer.installRuntime({ forceInstall: true });
"""


def test_iwer_headset_controller_moves_the_arm(browser: object, platform: object) -> None:
    if not IWER.exists():
        pytest.skip("node_modules/iwer is missing: `make test` installs it (npm ci)")
    ctx = browser.new_context()  # type: ignore[attr-defined]
    ctx.add_init_script(path=str(IWER))
    ctx.add_init_script(IWER_SETUP)
    try:
        console: list[str] = []
        page = join(ctx, platform, "vr")
        page.on("console", lambda m: console.append(m.text))
        before = settled(page)
        page.click("#xr-btn")
        try:
            page.wait_for_function("window.cobalt.xrSession", timeout=5_000)
        except Exception:
            raise AssertionError(page.inner_text("#help") + " | console: " + " / ".join(console)) from None
        page.wait_for_function("window.cobalt.device.command() !== null", timeout=5_000)
        # squeeze held (clutch), then the controller moves 8 cm forward (-z in WebXR) over ~1.6 s
        page.evaluate("window.__iwer.controllers.right.updateButtonValue('squeeze', 1)")
        page.wait_for_function("window.cobalt.device.command().engaged === true", timeout=3_000)
        page.evaluate(MOVE_FORWARD)
        moved = wait_hand(
            page, lambda p, g: p[0] - before[0] > 0.05, "the controller's motion should move the hand +x"
        )
        assert abs(moved[1] - before[1]) < 0.02 and abs(moved[2] - before[2]) < 0.02, (before, moved)
        # squeeze released: moving the controller back does not move the arm
        page.evaluate("window.__iwer.controllers.right.updateButtonValue('squeeze', 0)")
        page.wait_for_function("window.cobalt.device.command().engaged === false", timeout=3_000)
        page.evaluate("window.__iwer.controllers.right.position.z += 0.08")
        time.sleep(0.8)
        held, _ = hand(page)
        assert abs(held[0] - moved[0]) < 0.015, f"the arm must hold with the grip released: {moved} -> {held}"
        # motion 0.5x (the operator's setting): the same 8 cm controller motion moves the arm about 4 cm
        page.select_option("#scale", "0.5")
        page.evaluate("window.__iwer.controllers.right.updateButtonValue('squeeze', 1)")
        page.wait_for_function("window.cobalt.device.command().engaged === true", timeout=3_000)
        page.evaluate(MOVE_FORWARD)
        time.sleep(1.0)
        half, _ = hand(page)
        assert 0.02 < half[0] - held[0] < 0.06, f"at 0.5x, 8 cm should move the arm ~4 cm: {held} -> {half}"
        page.evaluate("window.__iwer.controllers.right.updateButtonValue('squeeze', 0)")
        page.evaluate("window.__iwer.controllers.right.updateButtonValue('trigger', 1)")
        wait_hand(page, lambda p, g: g < 50, "the trigger should close the gripper")
        no_errors(page)
    finally:
        ctx.close()


FORWARD = r"/twist v 0\.(?!00)\d\d -?0\.00 -?0\.00/"  # JS: a forward (+x) twist on a card


def test_device_page_shows_live_what_each_device_sends(browser: object, platform: object) -> None:
    """/devices: before joining, each card says whether the device is there and what it would send."""
    ctx = browser.new_context()  # type: ignore[attr-defined]
    ctx.add_init_script(GAMEPAD_SHIM)
    try:
        page = ctx.new_page()
        page.goto(f"{platform.http_url}/devices")  # type: ignore[attr-defined]
        page.wait_for_selector("#card-gamepad .state.ok", timeout=5_000)
        assert "connected: Xbox 360 Controller" in page.inner_text("#card-gamepad .state")
        assert "not detected" in page.inner_text("#card-spacemouse .state")
        # gamepad: stick forward -> +x twist; A -> the gripper action
        page.evaluate("window.__pad.axes[1] = -1; window.__pad.buttons[0] = {pressed: true, value: 1}")
        page.wait_for_function(
            f"{FORWARD}.test(document.querySelector('#card-gamepad .cmd').textContent)",
            timeout=3_000,
        )
        assert '"closed":true' in page.inner_text("#card-gamepad .cmd")
        # keyboard: W held -> +x twist
        page.keyboard.down("KeyW")
        page.wait_for_function(
            "/keydown KeyW/.test(document.querySelector('#card-keyboard .raw').textContent)"
            f" && {FORWARD}.test(document.querySelector('#card-keyboard .cmd').textContent)",
            timeout=3_000,
        )
        page.keyboard.up("KeyW")
        # 3D mouse: replayed reports -> the raw bytes and a +x twist
        page.evaluate(
            "([rid, bytes]) => window.devtest.onHidReport(rid, new DataView(new Uint8Array(bytes).buffer))",
            list(SPACEMOUSE_PUSH[0]),
        )
        page.wait_for_selector("#card-spacemouse .state.ok", timeout=3_000)
        assert "report 1: 03 00 fa fe 0b 00" in page.inner_text("#card-spacemouse .raw")
        assert re.search(r"twist v 0\.(?!00)\d\d 0\.00 0\.00", page.inner_text("#card-spacemouse .cmd"))
        # phone: motion enabled -> the orientation and an engaged pose
        cdp = ctx.new_cdp_session(page)
        cdp.send("DeviceOrientation.setDeviceOrientationOverride", {"alpha": 10, "beta": 60, "gamma": 5})
        page.click("#motion-btn")
        page.wait_for_selector("#card-phone .state.ok", timeout=3_000)
        assert "beta 60.0°" in page.inner_text("#card-phone .raw")
        assert "engaged" in page.inner_text("#card-phone .cmd")
    finally:
        ctx.close()


def test_phone_ar_session_moves_the_arm_as_on_android(browser: object, platform: object) -> None:
    """Android path: WebXR immersive-ar's viewer pose. IWER has no phone profile (Meta headsets only), so
    the emulated runtime is Quest 3's AR mode, in a mobile viewport with touch, driven as the phone."""
    if not IWER.exists():
        pytest.skip("node_modules/iwer is missing: `make test` installs it (npm ci)")
    ctx = browser.new_context(  # type: ignore[attr-defined]
        viewport={"width": 390, "height": 844}, is_mobile=True, has_touch=True
    )
    ctx.add_init_script(path=str(IWER))
    ctx.add_init_script(IWER_SETUP)
    try:
        page = join(ctx, platform, "phone")
        before = settled(page)
        page.tap("#xr-btn")
        page.wait_for_function(
            "window.cobalt.xrSession && window.cobalt.device.command() !== null", timeout=5_000
        )
        assert not page.evaluate("window.cobalt.orientationOn")  # AR gives the pose: no orientation path
        cdp = ctx.new_cdp_session(page)
        cx, cy = _centre(page, "#clutch-btn")
        # IWER has no dom-overlay: it lays its session canvas over the page, where Chrome on Android shows
        # the page (the client requests dom-overlay). Let touches through to the page, as Chrome would.
        page.evaluate("window.__iwer.canvasContainer.style.pointerEvents = 'none'")
        top = page.evaluate(
            f"document.elementFromPoint({cx}, {cy})?.id || document.elementFromPoint({cx}, {cy})?.tagName"
        )
        assert top == "clutch-btn", f"in the AR session the clutch must stay on top, found {top}"
        _touch(cdp, "touchStart", [(cx, cy, 0)])
        page.wait_for_function("window.cobalt.device.command().engaged === true", timeout=3_000)
        page.evaluate(  # the phone (the XR viewer) 8 cm forward over 1.6 s
            """() => new Promise((done) => { let i = 0;
               const t = setInterval(() => { window.__iwer.position.z -= 0.005;
                 if (++i === 16) { clearInterval(t); done(); } }, 100); })"""
        )
        moved = wait_hand(
            page, lambda p, g: p[0] - before[0] > 0.05, "moving the phone forward should move +x"
        )
        assert abs(moved[1] - before[1]) < 0.02 and abs(moved[2] - before[2]) < 0.02, (before, moved)
        _touch(cdp, "touchEnd", [])
        no_errors(page)
    finally:
        ctx.close()
