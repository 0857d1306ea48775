"""The worker's HTTP port (the metrics port): `/metrics`, `/livez` and `/readyz`.

One port for all three, so the pod exposes one port and the NetworkPolicy opens one. The verdicts
are `worker.health`'s; this module only serves them (200 or 503, the reason as the body) from a
daemon thread, which keeps answering while the tick thread is stuck: that is what lets the kubelet
see a hung tick as "not live" instead of a probe timeout it cannot tell from a slow node.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Iterable
from socketserver import ThreadingMixIn
from typing import Any
from wsgiref.simple_server import WSGIRequestHandler, WSGIServer, make_server

from prometheus_client import make_wsgi_app

from worker.health import HealthLimits, HealthState, Verdict, live, ready

_PROBES: dict[str, Callable[[HealthState, float, HealthLimits], Verdict]] = {"/livez": live, "/readyz": ready}


class _Server(ThreadingMixIn, WSGIServer):
    daemon_threads = True


class _QuietHandler(WSGIRequestHandler):
    def log_message(self, format: str, *args: Any) -> None:
        """Probes every few seconds would drown the worker's log."""


def make_app(state: HealthState, limits: HealthLimits, clock: Callable[[], float] = time.monotonic) -> Any:
    metrics = make_wsgi_app()

    def app(environ: dict[str, Any], start_response: Callable[..., Any]) -> Iterable[bytes]:
        probe = _PROBES.get(environ.get("PATH_INFO", ""))
        if probe is None:
            return metrics(environ, start_response)  # type: ignore[no-any-return]
        verdict = probe(state, clock(), limits)
        body = (verdict.reason + "\n").encode()
        status = "200 OK" if verdict.ok else "503 Service Unavailable"
        headers = [("Content-Type", "text/plain; charset=utf-8"), ("Content-Length", str(len(body)))]
        start_response(status, headers)
        return [body]

    return app


def serve(
    port: int, state: HealthState, limits: HealthLimits | None = None, addr: str = "0.0.0.0"
) -> WSGIServer:
    """Start serving on `port` in a daemon thread; returns the server (`shutdown()` stops it)."""
    server = make_server(
        addr, port, make_app(state, limits or HealthLimits()), _Server, handler_class=_QuietHandler
    )
    threading.Thread(target=server.serve_forever, name="worker-health", daemon=True).start()
    return server
