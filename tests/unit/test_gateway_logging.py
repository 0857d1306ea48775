"""The gateway's console: aioice's per-candidate INFO lines are off unless asked for."""

from __future__ import annotations

import subprocess
import sys

from tests.integration.conftest import ROOT

SCRIPT = """
import logging
from gateway.__main__ import configure_logging
configure_logging()
logging.getLogger("aioice.ice").info("Connection(0) Check CandidatePair(...) State.IN_PROGRESS")
logging.getLogger("aiortc").info("RTCPeerConnection connectionState")
logging.getLogger("cobalt.gateway").info("gateway listening")
logging.getLogger("aioice.ice").warning("ICE failed")
"""


def console(env: dict[str, str]) -> str:
    proc = subprocess.run(
        [sys.executable, "-c", SCRIPT],
        capture_output=True,
        text=True,
        cwd=ROOT,
        env={"PYTHONPATH": ROOT, **env},
        timeout=60,
    )
    assert proc.returncode == 0, proc.stderr
    return proc.stderr


def test_aioice_info_is_off_the_console_by_default_and_warnings_stay() -> None:
    out = console({})
    assert "gateway listening" in out and "ICE failed" in out
    assert "CandidatePair" not in out and "connectionState" not in out


def test_cobalt_log_libraries_shows_them_again() -> None:
    assert "CandidatePair" in console({"COBALT_LOG_LIBRARIES": "1"})
