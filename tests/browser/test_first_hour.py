"""A newcomer's first hour with the web client, in real headless Chromium against a secured gateway,
a real worker and Redis (same namespace harness as test_web_client.py):

- no token: a visible banner with the gateway's reason (`not_authenticated`), the token field, and
  no reconnect loop; a pasted token connects;
- the region is a choice among the pools that exist; the favicon is served; the HUD is beside the
  video, not over the robot;
- "End: success" keeps the demo and the HUD's verdict does not carry into the next episode;
  "Discard" sends `discard` and saves nothing; after Leave the header no longer says "driving";
- a gamepad join without a gamepad says "no gamepad detected";
- a revoked token: the banner says `auth_revoked` and the page stops reconnecting;
- a join link (`/#token=...`) connects without the form.
"""

from __future__ import annotations

import time
import urllib.request
from pathlib import Path

import h5py
import pytest
import redis

from gateway.auth import create_token
from protocol.keys import REVOKED_USERS
from tests.browser.harness import chromium, first_page, in_netns, persistent_context


@pytest.mark.timeout(200)  # one Chromium for the whole first hour: longer than the default 120 s
def test_secure_flow_episodes_and_the_join_form(request: pytest.FixtureRequest, tmp_path: Path) -> None:
    pytest.importorskip("playwright")
    chromium()
    if in_netns(request, 180):
        return
    _first_hour(request, tmp_path)


def _text(page: object, selector: str) -> str:
    return page.inner_text(selector)  # type: ignore[attr-defined]


def _stays(page: object, expression: str, seconds: float) -> None:
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        assert page.evaluate(expression), expression  # type: ignore[attr-defined]
        time.sleep(0.25)


def _first_hour(request: pytest.FixtureRequest, tmp_path: Path) -> None:
    from playwright.sync_api import sync_playwright

    from tests.integration.conftest import SECRET, make_platform

    plat = make_platform(
        request.getfixturevalue("redis_server"),
        COBALT_ICE_LOOPBACK="1",
        COBALT_DATA_DIR=str(tmp_path),
        COBALT_RUN="hour",
    )
    try:
        plat.start_worker("w1", 1)
        plat.wait_workers(1)
        plat.start_gateway(open_mode=False)
        token = create_token(SECRET, "ada", ["lift"], 3600, time.time() - 1)
        with sync_playwright() as p:
            ctx = persistent_context(p, viewport={"width": 1100, "height": 800})
            try:
                page = first_page(ctx)
                page.goto(f"{plat.http_url}/?device=keyboard")

                # --- no token: banner with the reason, token field, no reconnect loop
                page.wait_for_selector("#banner:not([hidden])", timeout=10_000)
                assert "not_authenticated" in _text(page, "#banner")
                assert page.is_visible("#token") and page.is_hidden("#join")
                connects = page.evaluate("window.cobalt.connects")
                _stays(page, f"window.cobalt.connects === {connects}", 4.0)  # reconnects every 1.5 s before

                # --- the favicon the page names is served
                href = page.evaluate("document.querySelector('link[rel=icon]').href")
                with urllib.request.urlopen(href, timeout=5) as resp:
                    assert resp.status == 200 and resp.headers["Content-Type"].startswith("image/svg")

                # --- a pasted token connects; regions are the served pools
                page.fill("#token", token)
                page.click("#token-btn")
                page.wait_for_selector("#task option[value=lift]", state="attached", timeout=10_000)
                assert page.is_hidden("#banner") and _text(page, "#status") == "connected as ada"
                regions = page.eval_on_selector_all("#region option", "os => os.map(o => o.value)")
                assert regions == ["local"]
                assert page.evaluate("document.getElementById('region').tagName") == "SELECT"

                # --- join; the HUD is beside the picture
                page.click("#join-btn")
                page.wait_for_function("window.cobalt.lastState !== null", timeout=15_000)
                video, hud = page.locator("#video").bounding_box(), page.locator("#hud").bounding_box()
                assert video and hud
                overlap_x = min(video["x"] + video["width"], hud["x"] + hud["width"]) - max(
                    video["x"], hud["x"]
                )
                overlap_y = min(video["y"] + video["height"], hud["y"] + hud["height"]) - max(
                    video["y"], hud["y"]
                )
                assert overlap_x <= 0 or overlap_y <= 0, (video, hud)

                # --- End: success keeps the demo; the next episode's HUD starts clean
                page.keyboard.down("KeyW")
                time.sleep(1.0)
                page.keyboard.up("KeyW")
                first = page.evaluate("window.cobalt.episode")
                page.click("#success-btn")
                page.wait_for_function(
                    "window.cobalt.lastEpisode && window.cobalt.lastEpisode.kept", timeout=15_000
                )
                ended = page.evaluate("window.cobalt.lastEpisode")
                assert (ended["reason"], ended["operator_success"]) == ("end", True)
                page.wait_for_function(f"window.cobalt.episode === {first + 1}", timeout=10_000)
                time.sleep(0.5)
                assert _text(page, "#hud-success") == "–"
                assert f"saved as {ended['demo']}" in _text(page, "#status")
                assert "you said success" in _text(page, "#status")

                # --- Discard: the message is `discard` and nothing is saved
                page.keyboard.down("KeyA")
                time.sleep(0.6)
                page.keyboard.up("KeyA")
                # The release reaches the arm before the click: a still-moving command applied in the
                # next episode would count as its motion (docs/metrics.md, "What counts as a demo").
                released = page.evaluate("window.cobalt.seq") + 1
                page.wait_for_function(f"window.cobalt.lastState.seq >= {released}", timeout=5_000)
                page.click("#discard-btn")
                page.wait_for_function(
                    "window.cobalt.lastEpisode && window.cobalt.lastEpisode.reason === 'discard'",
                    timeout=15_000,
                )
                assert page.evaluate("window.cobalt.lastEpisode.kept") is False
                assert "not saved" in _text(page, "#status")

                # --- Leave: the header no longer says driving
                page.click("#leave-btn")
                page.wait_for_selector("#join:not([hidden])", timeout=10_000)
                assert "driving" not in _text(page, "#status")

                # --- a gamepad join without a gamepad says so
                page.select_option("#device", "gamepad")
                page.click("#join-btn")
                page.wait_for_function(
                    "document.getElementById('hud-control').textContent.includes('no gamepad detected')",
                    timeout=15_000,
                )

                # --- revoked: banner with auth_revoked, and the page stops reconnecting
                redis.Redis.from_url(plat.redis_url).hset(REVOKED_USERS, "ada", time.time())
                page.wait_for_function(
                    "document.getElementById('banner').textContent.includes('auth_revoked')", timeout=15_000
                )
                assert page.is_visible("#token")
                connects = page.evaluate("window.cobalt.connects")
                _stays(page, f"window.cobalt.connects === {connects}", 4.0)

                # --- a join link (what `cobalt up --secure` and `token create --url` print) connects
                from cobalt.up import join_link

                other = ctx.new_page()
                bea = create_token(SECRET, "bea", ["lift"], 3600, time.time())
                other.goto(join_link(plat.http_url, bea))
                other.wait_for_function(
                    "document.getElementById('status').textContent === 'connected as bea'", timeout=10_000
                )
                assert other.is_hidden("#banner") and other.is_hidden("#auth")
            finally:
                ctx.close()
    finally:
        plat.stop()
    with h5py.File(tmp_path / "lift-hour.hdf5", "r") as f:
        demos = list(f["data"])
        reasons = {d: f["data"][d].attrs["end_reason"] for d in demos}
        assert demos == [ended["demo"]], reasons  # not the discarded, left or idle gamepad episodes
        attrs = f["data"][ended["demo"]].attrs
        assert (attrs["operator"], attrs["device"], attrs["end_reason"]) == ("ada", "keyboard", "end")
