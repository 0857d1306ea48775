"""The task catalog and pools as a client sees them, through the real gateway, worker and Redis:
a join right after a worker registers finds its task (the gateway re-reads the catalog on a miss
instead of answering "unknown_task; known: none yet"), and a region no worker serves is said so."""

from __future__ import annotations

from tests.conftest import RedisServer
from tests.integration.conftest import Client, make_platform


async def test_a_join_right_after_the_first_worker_registers_is_assigned(redis_server: RedisServer) -> None:
    plat = make_platform(redis_server)
    try:
        plat.start_gateway()  # before any worker: its catalog is empty
        c = await Client.connect(plat.ws_url)
        welcome = await c.hello()
        assert welcome["tasks"] == []
        plat.start_worker("w", 1)
        plat.wait_workers(1)  # registered; the gateway's periodic catalog read is up to 2 s away
        reply = await c.join(device="gamepad")
        assert reply["type"] == "assigned", reply
        await c.close()
    finally:
        plat.stop()


async def test_a_region_no_worker_serves_is_refused_with_the_regions_that_have_workers(
    redis_server: RedisServer,
) -> None:
    plat = make_platform(redis_server)
    try:
        plat.start_basic(1)
        c = await Client.connect(plat.ws_url)
        welcome = await c.hello()
        assert welcome["regions"] == {"lift": ["local"]}  # what the web client offers
        err = await c.join(region="mars")
        assert (err["type"], err["code"], err["fatal"]) == ("error", "unknown_region", False)
        assert "mars" in err["reason"] and "local" in err["reason"]
        assert (await c.join(region="local"))["type"] == "assigned"  # the session is still usable
        await c.close()
    finally:
        plat.stop()
