"""Device event -> the worker state reflecting it, per device, measured in headless Chromium.

For each device the page joins `lift` through a real gateway and worker, then N times: a device
event happens (a key goes down, the gamepad shim's stick moves, a recorded SpaceMouse report is
replayed, the CDP orientation override changes, IWER's controller moves), the page marks the time
(performance.now()) and the client's last sent seq at that event, and the latency is the time until
the first `state` message on the WebSocket whose `seq` is newer: the command carrying the event was
sent (at the next 20 Hz tick: up to 50 ms of sampling), relayed by the gateway, applied by the worker
and its state came back. The devices' inputs are the test harness's (tests/browser/test_devices.py).

    python -m benchmarks.bench_device_latency            # ~1 min on 2 cores
    python -m benchmarks.bench_device_latency --events 30
"""

from __future__ import annotations

import argparse
import datetime
import os
import tempfile
import time

import numpy as np

from tests.browser.harness import CHROMIUM, FLAGS
from tests.browser.test_devices import (
    GAMEPAD_SHIM,
    IWER,
    IWER_SETUP,
    SPACEMOUSE_PUSH,
    SPACEMOUSE_RELEASE,
    join,
)
from tests.conftest import RedisServer
from tests.integration.conftest import make_platform

# Arms the probe: the next state whose seq is newer than the client's seq now ends the measurement.
MARK = """() => { const app = window.cobalt, seq0 = app.seq, t0 = performance.now();
  window.__lat = window.__lat || [];
  const h = (ev) => { const m = JSON.parse(ev.data);
    if (m.type === "state" && m.seq > seq0) {
      app.ws.removeEventListener("message", h); window.__lat.push(performance.now() - t0); } };
  app.ws.addEventListener("message", h); }"""


def _events(page, kind: str, n: int, cdp=None) -> list[float]:  # type: ignore[no-untyped-def]
    for i in range(n):
        if kind == "keyboard":
            page.evaluate(f"window.addEventListener('keydown', {MARK}, {{once: true}})")
            page.keyboard.down("KeyW")
            time.sleep(0.15)
            page.keyboard.up("KeyW")
        elif kind == "gamepad":
            page.evaluate(f"({MARK})(); window.__pad.axes[1] = {-0.6 if i % 2 else 0.6}")
        elif kind == "spacemouse":
            rid, data = (SPACEMOUSE_PUSH if i % 2 else SPACEMOUSE_RELEASE)[0]
            page.evaluate(
                f"([rid, b]) => {{ ({MARK})(); "
                "window.cobalt.onHidReport(rid, new DataView(new Uint8Array(b).buffer)); }",
                [rid, data],
            )
        elif kind == "phone":
            page.evaluate(f"window.addEventListener('deviceorientation', {MARK}, {{once: true}})")
            cdp.send(
                "DeviceOrientation.setDeviceOrientationOverride", {"alpha": 10, "beta": 60, "gamma": i % 2}
            )
        elif kind == "vr":
            page.evaluate(
                f"({MARK})(); window.__iwer.controllers.right.position.z += {0.002 if i % 2 else -0.002}"
            )
        time.sleep(0.2)
    time.sleep(0.5)
    return page.evaluate("window.__lat || []")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--events", type=int, default=20)
    args = ap.parse_args()
    from playwright.sync_api import sync_playwright

    print(f"{datetime.datetime.now(datetime.UTC):%Y-%m-%d %H:%M} UTC; load average {os.getloadavg()}")
    rs = RedisServer()
    plat = make_platform(rs, COBALT_RECORD="0", COBALT_DATA_DIR=tempfile.mkdtemp())
    try:
        plat.start_worker("w1", 2)
        plat.wait_workers(1)
        plat.start_gateway()
        with sync_playwright() as p:
            b = p.chromium.launch(executable_path=CHROMIUM, headless=True, args=FLAGS)
            print(f"{'device':<11} {'n':>3} {'p50 ms':>7} {'p95 ms':>7} {'max ms':>7}")
            for kind in ("keyboard", "gamepad", "spacemouse", "phone", "vr"):
                ctx = b.new_context(
                    **(
                        {"is_mobile": True, "has_touch": True, "viewport": {"width": 390, "height": 844}}
                        if kind == "phone"
                        else {}
                    )
                )
                if kind == "gamepad":
                    ctx.add_init_script(GAMEPAD_SHIM)
                if kind == "vr":
                    ctx.add_init_script(path=str(IWER))
                    ctx.add_init_script(IWER_SETUP)
                page = join(ctx, plat, kind)
                cdp = None
                if kind == "phone":
                    cdp = ctx.new_cdp_session(page)
                    cdp.send(
                        "DeviceOrientation.setDeviceOrientationOverride",
                        {"alpha": 10, "beta": 60, "gamma": 0},
                    )
                    page.dispatch_event("#clutch-btn", "pointerdown")  # enables motion, engages
                if kind == "vr":
                    page.click("#xr-btn")
                    page.wait_for_function("window.cobalt.device.command() !== null", timeout=5_000)
                lat = np.array(_events(page, kind, args.events, cdp))
                if len(lat):
                    print(
                        f"{kind:<11} {len(lat):>3} {np.percentile(lat, 50):>7.1f} "
                        f"{np.percentile(lat, 95):>7.1f} {lat.max():>7.1f}",
                        flush=True,
                    )
                else:
                    print(f"{kind:<11}   0  (no state reflected the events)")
                ctx.close()
            b.close()
    finally:
        plat.stop()
        rs.stop()
    print(f"load average after {os.getloadavg()}")


if __name__ == "__main__":
    main()
