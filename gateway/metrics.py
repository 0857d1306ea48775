"""Prometheus metrics of the gateway: base units, labels task and region only (never user or session)."""

from prometheus_client import Counter, Gauge, Histogram

from protocol.messages import ErrorCode

CONNECTIONS = Gauge("cobalt_gateway_connections", "Open client WebSocket connections")
MESSAGES = Counter("cobalt_gateway_messages_received_total", "Client messages received")
DROPPED = Counter("cobalt_gateway_dropped_messages_total", "State messages dropped for slow clients")
ERRORS = Counter("cobalt_gateway_errors_total", "Typed errors sent to clients", ["code"])
SESSIONS = Gauge("cobalt_gateway_sessions", "Sessions holding a slot", ["task", "region"])
QUEUE = Gauge("cobalt_gateway_queue_length", "Sessions waiting for a slot (whole pool)", ["task", "region"])
REHOMED = Counter(
    "cobalt_gateway_rehomed_sessions_total", "Sessions moved off a dead worker", ["task", "region"]
)
ASSIGN_SECONDS = Histogram(
    "cobalt_gateway_assignment_seconds",
    "Join to slot assignment, queue wait included",
    ["task", "region"],
    buckets=(0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1, 2.5, 5, 10, 30, 60, 300),
)
LATENCY = Histogram(
    "cobalt_gateway_latency_seconds",
    "Client-reported latencies",
    ["task", "region", "kind"],
    buckets=(0.005, 0.01, 0.02, 0.03, 0.05, 0.075, 0.1, 0.15, 0.2, 0.3, 0.5, 1.0),
)


def count_error(code: str) -> None:
    """Every typed error the gateway sends (and every refused upgrade) is counted here, once."""
    ERRORS.labels(code).inc()


REDIS_UP = Gauge("cobalt_gateway_redis_up", "1 while the gateway's last Redis round trip succeeded, else 0")

# Every error code exists from the start at 0: a bounded set of series, and rate() sees the first error.
for _code in sorted({v for k, v in vars(ErrorCode).items() if k.isupper() and isinstance(v, str)}):
    ERRORS.labels(_code)
ERRORS.labels("origin_refused")


def prepare_pool(task: str, region: str) -> None:
    """Create a pool's series at 0 when the gateway first serves it: increase() and the alerts then see
    the first re-homed session, and the series count does not depend on which events happened."""
    for metric in (SESSIONS, QUEUE, REHOMED, ASSIGN_SECONDS):
        metric.labels(task, region)
