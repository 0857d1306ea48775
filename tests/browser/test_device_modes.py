"""The 3D mouse's mode switch, the per-platform guidance, and the phone's wake lock and vibration, in real
headless Chromium through the real gateway and worker (helpers and fixtures: test_devices.py).

- SpaceMouse: recorded WebHID report bytes replayed into the page's parser, as in test_devices.py; the
  mode button restricts the cap to translation only, then rotation only.
- Phone: a mobile viewport with touch. `navigator.vibrate` and `navigator.wakeLock.request` are the
  browser's own, wrapped by an init script that records each call and passes it through (a SPY: headless
  Chromium has no motor and no screen to keep on, so what a user would feel is the call). A second
  context removes both APIs, as iOS Safari lacks vibrate and older browsers the wake lock: the client
  must say so and keep driving. The cut-off (the buzz's trigger) is tripped the way a dropped phone
  trips it: one touch drag that jumps the commanded pose by 20 cm in one step.
"""

from __future__ import annotations

import math
import time

from tests.browser.test_devices import (
    _centre,
    _replay,
    _report,
    _touch,
    hand,
    join,
    platform,
    settled,
    wait_hand,
)

__all__ = ["platform"]  # the module-scoped fixture, shared with test_devices.py (`browser`: conftest.py)

# The cap pushed away from the operator (device -y: robot +x) and twisted (device -z: robot +yaw) at once.
PUSH_AND_TWIST = [(1, _report(0, -262, 0)), (2, _report(0, 0, -262))]
RELEASE = [(1, _report(0, 0, 0)), (2, _report(0, 0, 0))]


def _angle(q0: list[float], q1: list[float]) -> float:
    dot = abs(sum(a * b for a, b in zip(q0, q1, strict=True)))
    return 2 * math.acos(min(1.0, dot))


def _hold(page: object, reports: list[tuple[int, list[int]]], seconds: float) -> None:
    """The cap held for `seconds` (a real device repeats its reports while deflected)."""
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        _replay(page, reports)
        time.sleep(0.05)
    _replay(page, RELEASE)


def test_spacemouse_mode_switch_limits_the_cap_to_translation_or_rotation(
    browser: object, platform: object
) -> None:
    ctx = browser.new_context()  # type: ignore[attr-defined]
    try:
        page = join(ctx, platform, "spacemouse")
        assert page.inner_text("#sm-mode-btn") == "3D mouse: 6-DoF"
        page.click("#sm-mode-btn")
        assert page.inner_text("#sm-mode-btn") == "3D mouse: translation only"
        before = settled(page)
        q0 = page.evaluate("window.cobalt.lastState.ee.q")
        _hold(page, PUSH_AND_TWIST, 1.0)
        moved = wait_hand(page, lambda p, g: p[0] - before[0] > 0.03, "translation only: the push moves +x")
        time.sleep(0.5)
        q1 = page.evaluate("window.cobalt.lastState.ee.q")
        assert _angle(q0, q1) < 0.05, (
            f"translation only: the twist must not turn the hand ({_angle(q0, q1):.3f} rad)"
        )

        page.click("#sm-mode-btn")
        assert page.inner_text("#sm-mode-btn") == "3D mouse: rotation only"
        at = settled(page)
        _hold(page, PUSH_AND_TWIST, 1.0)
        page.wait_for_function(
            """(q0) => { const q = window.cobalt.lastState.ee.q;
               const dot = Math.abs(q.reduce((s, c, i) => s + c * q0[i], 0));
               return 2 * Math.acos(Math.min(1, dot)) > 0.2; }""",
            arg=q1,
            timeout=5_000,
        )
        time.sleep(0.5)
        turned, _ = hand(page)
        assert abs(turned[0] - at[0]) < 0.015, (
            f"rotation only: the push must not move the hand: {at} -> {turned}"
        )
        assert moved[0] > before[0]
        page.click("#sm-mode-btn")
        assert page.inner_text("#sm-mode-btn") == "3D mouse: 6-DoF"
        assert page.evaluate("window.cobalt.errors") == []
    finally:
        ctx.close()


def test_join_form_says_which_browser_drives_each_device(browser: object, platform: object) -> None:
    ctx = browser.new_context()  # type: ignore[attr-defined]
    try:
        page = ctx.new_page()
        page.goto(f"{platform.http_url}/")  # type: ignore[attr-defined]
        page.wait_for_selector("#device option[value=spacemouse]", state="attached", timeout=10_000)
        page.select_option("#device", "phone")
        assert "open this page on the phone itself" in page.inner_text("#device-help")  # a desktop browser
        page.select_option("#device", "vr")
        has_xr = page.evaluate("'xr' in navigator")
        text = page.inner_text("#device-help")
        assert ("B re-centres" in text) if has_xr else ("has no WebXR" in text), text
        page.select_option("#device", "spacemouse")
        has_hid = page.evaluate("'hid' in navigator")
        text = page.inner_text("#device-help")
        assert ("Connect 3D mouse" in text) if has_hid else ("has no WebHID" in text), text
    finally:
        ctx.close()
    iphone = browser.new_context(  # type: ignore[attr-defined]
        viewport={"width": 390, "height": 844},
        is_mobile=True,
        has_touch=True,
        user_agent="Mozilla/5.0 (iPhone; CPU iPhone OS 17_4 like Mac OS X) AppleWebKit/605.1.15 "
        "(KHTML, like Gecko) Version/17.4 Mobile/15E148 Safari/604.1",
    )
    try:
        page = iphone.new_page()
        page.goto(f"{platform.http_url}/?device=phone")  # type: ignore[attr-defined]
        page.wait_for_function("/allow motion/.test(document.getElementById('device-help').textContent)")
    finally:
        iphone.close()


SPY = """
// A SPY on the browser's own APIs: every call is recorded, then passed through.
window.__calls = { vibrate: [], wakeLock: [] };
const realVibrate = navigator.vibrate?.bind(navigator);
navigator.vibrate = (pattern) => {
  window.__calls.vibrate.push(pattern);
  return realVibrate ? realVibrate(pattern) : false;
};
if (navigator.wakeLock) {
  const realRequest = navigator.wakeLock.request.bind(navigator.wakeLock);
  navigator.wakeLock.request = (type) => { window.__calls.wakeLock.push(type); return realRequest(type); };
}
"""

WITHOUT = """
// As iOS Safari (no vibrate) and a browser without the Screen Wake Lock API.
delete Navigator.prototype.vibrate;
delete Navigator.prototype.wakeLock;
"""


def _phone(browser: object, script: str) -> object:
    ctx = browser.new_context(  # type: ignore[attr-defined]
        viewport={"width": 390, "height": 844}, is_mobile=True, has_touch=True, device_scale_factor=2
    )
    ctx.add_init_script(script)
    return ctx


def _cut_off(ctx: object, page: object) -> None:
    """Hold the clutch and jump the pad 400 px (20 cm) in one move: the worker's safety cut-off trips."""
    cdp = ctx.new_cdp_session(page)  # type: ignore[attr-defined]
    settled(page)
    cx, cy = _centre(page, "#clutch-btn")
    px, py = _centre(page, "#pad-xy")
    _touch(cdp, "touchStart", [(cx, cy, 0)])
    _touch(cdp, "touchStart", [(cx, cy, 0), (px, py, 1)])
    _touch(
        cdp, "touchMove", [(cx, cy, 0), (px, py - 2, 1)]
    )  # the phone's first pose (no motion sensors here)
    page.wait_for_function("window.cobalt.device.command()?.engaged", timeout=3_000)  # type: ignore[attr-defined]
    time.sleep(0.3)
    _touch(cdp, "touchMove", [(cx, cy, 0), (px, py - 400, 1)])
    page.wait_for_function(  # type: ignore[attr-defined]
        "/CUT OFF/.test(document.getElementById('hud-control').textContent)", timeout=5_000
    )
    _touch(cdp, "touchEnd", [])


def test_phone_keeps_the_screen_on_and_buzzes_on_cut_off(browser: object, platform: object) -> None:
    ctx = _phone(browser, SPY)
    try:
        page = join(ctx, platform, "phone")
        page.wait_for_function("window.__calls.wakeLock.length > 0", timeout=3_000)
        assert page.evaluate("window.__calls.wakeLock") == ["screen"]
        page.wait_for_function("window.cobalt.wakeLockState", timeout=3_000)
        state = page.evaluate("window.cobalt.wakeLockState")
        shown = page.inner_text("#hud-phone")
        assert ("screen kept on" if state == "held" else "wake lock refused") in shown, (state, shown)
        assert "vibration on cut-off and success" in shown
        _cut_off(ctx, page)
        page.wait_for_function("window.__calls.vibrate.length > 0", timeout=3_000)
        assert page.evaluate("window.__calls.vibrate") == [[80, 60, 80]]  # the cut-off's double buzz, once
        assert page.evaluate("window.cobalt.errors") == []
    finally:
        ctx.close()


def test_phone_without_vibration_or_wake_lock_says_so_and_keeps_driving(
    browser: object, platform: object
) -> None:
    ctx = _phone(browser, WITHOUT)
    try:
        page_errors: list[str] = []
        page = ctx.new_page()  # type: ignore[attr-defined]
        page.on("pageerror", lambda e: page_errors.append(str(e)))
        page.close()
        page = join(ctx, platform, "phone")
        page.on("pageerror", lambda e: page_errors.append(str(e)))
        assert page.evaluate("typeof navigator.vibrate === 'undefined' && !navigator.wakeLock")
        page.wait_for_function("/no wake lock here/.test(document.getElementById('hud-phone').textContent)")
        assert "no vibration here" in page.inner_text("#hud-phone")
        _cut_off(ctx, page)
        # still driving after the cut-off: release and re-engage, drag slowly, the hand follows
        cdp = ctx.new_cdp_session(page)
        before = settled(page)
        cx, cy = _centre(page, "#clutch-btn")
        px, py = _centre(page, "#pad-xy")
        _touch(cdp, "touchStart", [(cx, cy, 0)])
        _touch(cdp, "touchStart", [(cx, cy, 0), (px, py, 1)])
        for i in range(1, 21):
            _touch(cdp, "touchMove", [(cx, cy, 0), (px, py - 6 * i, 1)])
            time.sleep(0.05)
        wait_hand(page, lambda p, g: p[0] - before[0] > 0.03, "after the cut-off a slow drag moves +x again")
        _touch(cdp, "touchEnd", [])
        assert page_errors == []
    finally:
        ctx.close()


def test_device_page_cards_say_which_browser_drives_them_and_offer_the_mode(
    browser: object, platform: object
) -> None:
    ctx = browser.new_context()  # type: ignore[attr-defined]
    try:
        page = ctx.new_page()
        page.goto(f"{platform.http_url}/devices")  # type: ignore[attr-defined]
        page.wait_for_selector("#card-spacemouse .guide", timeout=5_000)
        guides = {
            k: page.inner_text(f"#card-{k} .guide")
            for k in ("keyboard", "gamepad", "spacemouse", "phone", "vr")
        }
        assert all(guides.values()), guides
        has_hid = page.evaluate("'hid' in navigator")
        assert (
            ("Connect 3D mouse" in guides["spacemouse"]) if has_hid else ("no WebHID" in guides["spacemouse"])
        )
        assert "open this page on the phone itself" in guides["phone"]
        # the mode button restricts what the card shows the cap would send
        page.click("#sm-mode-btn")  # translation only
        page.click("#sm-mode-btn")  # rotation only
        assert page.inner_text("#sm-mode-btn") == "mode: rotation only"
        page.evaluate(
            "([rid, bytes]) => window.devtest.onHidReport(rid, new DataView(new Uint8Array(bytes).buffer))",
            list(PUSH_AND_TWIST[0]),
        )
        page.evaluate(
            "([rid, bytes]) => window.devtest.onHidReport(rid, new DataView(new Uint8Array(bytes).buffer))",
            list(PUSH_AND_TWIST[1]),
        )
        page.wait_for_function(
            "/twist v 0.00 0.00 0.00 m\\/s · w 0.00 0.00 0\\.(?!00)\\d\\d/"
            ".test(document.querySelector('#card-spacemouse .cmd').textContent)",
            timeout=3_000,
        )
    finally:
        ctx.close()
