"""`cobalt up --prometheus`: the printed URL is a Prometheus that scrapes the gateway, the local
autoscaler and every worker, including one the autoscaler starts later; it stops with `cobalt up`."""

from __future__ import annotations

import re
import signal
import urllib.request
from collections.abc import Iterator
from typing import Any

import pytest

from cobalt.monitor import LocalPrometheus
from tests.integration.conftest import Client, wait_for
from tests.integration.test_cobalt_up import CobaltUp

pytestmark = pytest.mark.timeout(240)


@pytest.fixture
def up_with_prometheus(tmp_path: object) -> Iterator[tuple[CobaltUp, LocalPrometheus]]:
    up = CobaltUp("--slots", "1", "--min-workers", "1", "--max-workers", "2", "--scale-down-delay", "60",
                  "--video", "off", "--prometheus")
    try:
        wait_for(lambda: "Ctrl-C stops" in up.output or up.proc.poll() is not None, 90, "cobalt up")
        assert up.proc.poll() is None, up.output
        match = re.search(r"Prometheus at (http://127\.0\.0\.1:(\d+))/", up.output)
        assert match, up.output
        prom = LocalPrometheus()
        prom.port = int(match.group(2))  # a client of the running one: only its query methods are used
        yield up, prom
    finally:
        if up.proc.poll() is None:
            up.proc.send_signal(signal.SIGINT)
            up.proc.wait(30)


def _value(prom: LocalPrometheus, expr: str) -> Any:
    result = prom.query(expr)
    return result[0]["value"] if result else None


async def test_cobalt_up_prometheus_scrapes_every_service_and_follows_autoscaling(
    up_with_prometheus: tuple[CobaltUp, LocalPrometheus],
) -> None:
    up, prom = up_with_prometheus
    wait_for(lambda: prom.targets_up() == {"gateway": 1, "worker": 1, "operator": 1}, 60, "3 targets up")
    url = f"ws://127.0.0.1:{up.port}/ws"
    clients = [await Client.connect(url) for _ in range(2)]
    for c in clients:
        await c.hello()
    assert (await clients[0].join())["type"] == "assigned"
    assert (await clients[1].join())["type"] == "queued"
    await clients[1].expect("assigned", timeout=60)  # the autoscaler started a second worker
    wait_for(lambda: prom.targets_up().get("worker") == 2, 30, "the new worker is scraped")
    for expr in ('sum(cobalt_worker_slots_used{task="lift", region="local"})',  # each scraped every 5 s
                 'cobalt_gateway_sessions{task="lift", region="local"}',
                 'cobalt_operator_workers{task="lift", region="local"}'):
        wait_for(lambda e=expr: _value(prom, e) == 2, 30, f"{expr} == 2")
    # The second client waited in the queue; once it is served the gauge must fall back (it used to
    # keep its last value while no session of this gateway was queued).
    wait_for(lambda: _value(prom, 'cobalt_gateway_queue_length{task="lift", region="local"}') == 0, 30,
             "queue length back to 0")
    for c in clients:
        await c.close()
    up.proc.send_signal(signal.SIGINT)
    assert up.proc.wait(30) == 0
    with pytest.raises(OSError):
        urllib.request.urlopen(f"{prom.url}/-/ready", timeout=2)
