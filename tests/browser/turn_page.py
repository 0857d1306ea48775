"""`python turn_page.py URL SECONDS`: open the web client in headless Chromium, join, and report as
one JSON line what the media did within SECONDS: frames decoded, the ICE state, and the type of the
browser's candidate in the selected pair ("relay": through TURN). Run inside the browser's network
namespace by tests/browser/test_turn.py (Playwright and Chromium live in that namespace with it).
"""

from __future__ import annotations

import json
import sys
import tempfile
import time

from playwright.sync_api import sync_playwright

FLAGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
    "--autoplay-policy=no-user-gesture-required",
    "--disable-features=WebRtcHideLocalIpsWithMdns",
]

SELECTED = """async () => {
  const pc = window.cobalt.video && window.cobalt.video.pc;
  if (!pc) return {ice: null, local: null, remote: null};
  const stats = await pc.getStats();
  let pair = null;
  stats.forEach((s) => {
    if (s.type === "transport" && s.selectedCandidatePairId) pair = stats.get(s.selectedCandidatePairId);
  });
  const type = (id) => (id && stats.get(id) ? stats.get(id).candidateType : null);
  return {ice: pc.iceConnectionState, local: pair && type(pair.localCandidateId),
          remote: pair && type(pair.remoteCandidateId)};
}"""


def main(url: str, seconds: float) -> dict[str, object]:
    with sync_playwright() as p:
        ctx = p.chromium.launch_persistent_context(
            tempfile.mkdtemp(prefix="cobalt-turn-chromium-"),
            executable_path="/usr/bin/chromium",
            headless=True,
            args=FLAGS,
        )
        try:
            page = ctx.pages[0] if ctx.pages else ctx.new_page()
            page.goto(f"{url}/?device=keyboard")
            page.wait_for_selector("#task option[value=lift]", state="attached", timeout=20_000)
            page.wait_for_function("window.cobalt.iceServers !== undefined", timeout=10_000)
            ice_servers = page.evaluate("window.cobalt.iceServers")
            page.click("#join-btn")
            page.wait_for_function("window.cobalt.assigned !== null", timeout=20_000)
            deadline = time.monotonic() + seconds
            frames = 0
            while time.monotonic() < deadline:
                stats = page.evaluate("window.cobalt.video ? window.cobalt.video.poll() : null")
                frames = int(stats["framesDecoded"]) if stats else 0
                if frames >= 10:
                    break
                time.sleep(0.5)
            selected = page.evaluate(SELECTED)
            return {"frames": frames, "ice_servers": ice_servers, **selected}
        finally:
            ctx.close()


if __name__ == "__main__":
    print(json.dumps(main(sys.argv[1], float(sys.argv[2]))), flush=True)
