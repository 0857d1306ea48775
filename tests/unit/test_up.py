"""`cobalt up --task X` is ready when the gateway serves task X, not when it serves `lift`."""

from __future__ import annotations

import asyncio

from websockets.datastructures import Headers
from websockets.http11 import Request

from cobalt.up import serves
from gateway.routes import Health, Routes
from protocol.settings import Settings


def healthz(tasks: list[str]) -> bytes:
    routes = Routes(Settings(), lambda: Health(True, 0, tasks, True))
    request = Request("/healthz", Headers())
    response = asyncio.run(routes.process_request(None, request))  # type: ignore[arg-type]
    assert response is not None and response.status_code == 200
    return response.body


def test_up_waits_for_its_own_task() -> None:
    assert not serves(healthz([]), "stack")
    assert not serves(healthz(["lift"]), "stack")  # what `cobalt up --task stack` used to accept
    assert serves(healthz(["lift", "stack"]), "stack")
    assert not serves(healthz(["lift_big"]), "lift")  # a name, not a substring
    assert not serves(b"<html>not json</html>", "lift")
