"""The gateway's HTTP routes, served beside the WebSocket on the same port.

`/ws` (the upgrade: origin check, refused while draining), `/healthz`, `/metrics`, `/tasks.json` (the
catalog the workers publish, for the web client's task picker), `/ice.json` and
the static web client. Everything else is a 404; paths never leave `gateway/web/`.
"""

from __future__ import annotations

import mimetypes
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from http import HTTPStatus
from pathlib import Path

import msgspec
from prometheus_client import CONTENT_TYPE_LATEST, generate_latest
from websockets.asyncio.server import ServerConnection
from websockets.datastructures import Headers
from websockets.http11 import Request, Response

from gateway import ice, metrics
from protocol.settings import Settings

WEB_ROOT = Path(__file__).parent / "web"
_encode = msgspec.json.Encoder().encode


@dataclass(frozen=True)
class Health:
    redis: bool
    sessions: int
    tasks: list[str]
    accepting: bool  # False while draining: no new connections


class Routes:
    def __init__(
        self,
        settings: Settings,
        health: Callable[[], Health],
        catalog: Callable[[], Mapping[str, object]] = dict,
    ) -> None:
        self.settings = settings
        self.health = health
        self.catalog = catalog
        self.allowed = [o.strip() for o in settings.allowed_origins.split(",") if o.strip()]
        # parsed at start: a malformed ICE or TURN setting stops the gateway with the reason
        self.ice_static = ice.static_servers(settings.ice_servers)
        self.turn = ice.parse_turn(settings.turn_urls, settings.turn_secret, settings.turn_ttl_s)

    async def process_request(self, connection: ServerConnection, request: Request) -> Response | None:
        path = request.path.split("?", 1)[0]
        if path == "/ws":
            origin = request.headers.get("Origin")
            if origin is not None and not self.origin_allowed(origin, request.headers.get("Host", "")):
                metrics.count_error("origin_refused")
                return response(HTTPStatus.FORBIDDEN, b"origin not allowed\n", "text/plain")
            if not self.health().accepting:
                return response(HTTPStatus.SERVICE_UNAVAILABLE, b"shutting down\n", "text/plain")
            return None
        if path == "/livez":  # liveness: the process serves HTTP; never Redis (an outage must not restart us)
            return response(HTTPStatus.OK, b"ok\n", "text/plain")
        if path == "/healthz":
            h = self.health()
            body = _encode(
                {
                    "status": "ok" if h.redis else "degraded",
                    "redis": h.redis,
                    "sessions": h.sessions,
                    "tasks": h.tasks,
                }
            )
            status = HTTPStatus.OK if h.redis else HTTPStatus.SERVICE_UNAVAILABLE
            return response(status, body, "application/json")
        if path == "/metrics":
            return response(HTTPStatus.OK, generate_latest(), CONTENT_TYPE_LATEST)
        if path == "/tasks.json":  # each task's task_info, as workers publish it
            return response(HTTPStatus.OK, _encode(self.catalog()), "application/json")
        if path == "/ice.json":  # the browser's STUN/TURN servers; TURN credentials minted per request
            body = _encode(ice.servers(self.ice_static, self.turn, "browser", time.time()))
            return response(HTTPStatus.OK, body, "application/json")
        return static(path)

    def origin_allowed(self, origin: str, host: str) -> bool:
        """Browsers send Origin: refuse pages of other sites (cross-site WebSocket hijacking)."""
        if "*" in self.allowed or origin in self.allowed:
            return True
        return origin.split("://", 1)[-1] == host  # same origin as the gateway itself


def response(status: HTTPStatus, body: bytes, content_type: str) -> Response:
    headers = Headers(
        [("Content-Type", content_type), ("Content-Length", str(len(body))), ("Cache-Control", "no-store")]
    )
    return Response(status.value, status.phrase, headers, body)


# Pages by their short address: the client, and the device test page operators open before joining.
PAGES = {"": "index.html", "/": "index.html", "/devices": "devices.html"}


def static(path: str) -> Response:
    rel = PAGES.get(path, path.lstrip("/"))
    target = (WEB_ROOT / rel).resolve()
    if WEB_ROOT.resolve() not in target.parents or not target.is_file():
        return response(HTTPStatus.NOT_FOUND, b"not found\n", "text/plain")
    ctype = mimetypes.guess_type(target.name)[0] or "application/octet-stream"
    return response(HTTPStatus.OK, target.read_bytes(), ctype)
