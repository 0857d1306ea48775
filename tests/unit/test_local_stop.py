"""A local platform waits for a SIGTERMed gateway as long as its shutdown takes: its grace for the
clients to leave, one close timeout for those that do not answer, and a margin to release their
sessions (killed sooner, it left them claimed: tests/integration/test_faults.py has the real one)."""

from __future__ import annotations

import sys

from protocol.local import GATEWAY_CLOSE_S, GATEWAY_EXIT_MARGIN_S, Processes, gateway_stop_s
from protocol.settings import Settings


def test_the_wait_follows_the_gateways_own_grace() -> None:
    assert gateway_stop_s({}) == Settings.shutdown_grace_s + GATEWAY_CLOSE_S + GATEWAY_EXIT_MARGIN_S
    assert gateway_stop_s({"COBALT_SHUTDOWN_GRACE_S": "30"}) == 30 + GATEWAY_CLOSE_S + GATEWAY_EXIT_MARGIN_S
    assert gateway_stop_s({"COBALT_SHUTDOWN_GRACE_S": "1"}) > GATEWAY_CLOSE_S  # never less than a close


def test_a_gateway_is_remembered_with_the_environment_it_was_started_with() -> None:
    procs = Processes()
    procs.spawn("gateway", [sys.executable, "-c", "pass"], {"COBALT_SHUTDOWN_GRACE_S": "2", "PATH": ""})
    try:
        (child,) = procs.named("gateway")
        assert gateway_stop_s(child.env) == 2 + GATEWAY_CLOSE_S + GATEWAY_EXIT_MARGIN_S
    finally:
        procs.stop()
    assert procs.children == []
