"""What the browser tests share: Debian's headless Chromium with the flags WebRTC needs here, and the
private network namespace a WebRTC test re-executes itself in.

Chromium offers only non-loopback ICE candidates outside a private namespace, so `in_netns` re-runs
the calling test (alone, in a child pytest) under `unshare -n` (as root) or `unshare -rn` (an
unprivileged user namespace), after `ip link set lo up`. Everything the test then starts
(redis-server, gateway, worker, Chromium) is a child inside it, and no packet can leave loopback.
Without unshare the test runs in place.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest

CHROMIUM = "/usr/bin/chromium"
ROOT = Path(__file__).resolve().parents[2]
IN_NETNS = "COBALT_IN_NETNS"
FLAGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
    "--autoplay-policy=no-user-gesture-required",
    "--allow-loopback-in-peer-connection",
    "--disable-features=WebRtcHideLocalIpsWithMdns",
]


def chromium() -> str:
    """Debian's Chromium (installed on the fly as root where apt-get can); the test skips without it."""
    if not os.path.exists(CHROMIUM) and os.geteuid() == 0 and shutil.which("apt-get"):
        subprocess.run(
            ["apt-get", "install", "-y", "chromium"],
            env={**os.environ, "DEBIAN_FRONTEND": "noninteractive"},
            capture_output=True,
            timeout=300,
        )
    if not os.path.exists(CHROMIUM):
        pytest.skip(f"{CHROMIUM} is missing and could not be installed (apt-get install chromium)")
    return CHROMIUM


def unshare_argv() -> list[str] | None:
    """The namespace launcher that works here, or None (run in place)."""
    if shutil.which("unshare") is None or shutil.which("ip") is None:
        return None
    for argv in (["unshare", "-n"], ["unshare", "-rn"]) if os.geteuid() == 0 else (["unshare", "-rn"],):
        if subprocess.run([*argv, "true"], capture_output=True).returncode == 0:
            return argv
    return None


def in_netns(request: pytest.FixtureRequest, timeout: float) -> bool:
    """Re-run this test inside a private network namespace; True when it ran there (the caller returns),
    False when the caller is already inside one or none can be made (it runs the test in place)."""
    launcher = unshare_argv()
    if os.environ.get(IN_NETNS) == "1" or launcher is None:
        return False
    inner = (
        f"ip link set lo up && exec {sys.executable} -m pytest -q -s -p no:cacheprovider "
        f"'{request.node.path}::{request.node.name}'"
    )
    proc = subprocess.run(
        [*launcher, "sh", "-c", inner],
        cwd=ROOT,
        env={**os.environ, IN_NETNS: "1"},
        capture_output=True,
        text=True,
        timeout=timeout,
    )
    print(proc.stdout[-6000:])
    assert proc.returncode == 0, f"inner run failed:\n{proc.stdout[-6000:]}\n{proc.stderr[-3000:]}"
    return True


def persistent_context(playwright: object, **options: object) -> object:
    """A Chromium context with its own fresh profile directory (`options`: the context's, e.g. viewport);
    the caller closes it. Its first page: `first_page`."""
    return playwright.chromium.launch_persistent_context(  # type: ignore[attr-defined]
        tempfile.mkdtemp(prefix="cobalt-chromium-"),
        executable_path=CHROMIUM,
        headless=True,
        args=FLAGS,
        **options,
    )


def first_page(ctx: object) -> object:
    """The page a persistent context opened with (a new one if it opened none)."""
    return ctx.pages[0] if ctx.pages else ctx.new_page()  # type: ignore[attr-defined]
