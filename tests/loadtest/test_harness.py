"""The harness itself, against a real local platform (redis-server, a worker, a gateway).

1. It counts every message: what the clients sent equals the gateway's own
   `cobalt_gateway_messages_received_total` over the run (the platform is private to the test, so
   there is no other traffic), every client is served, and no state goes missing; and its synthetic
   operators, aimed at the cube, lift it (the worker's own success in their states).
2. A worker slowed from outside shows up as tick overruns in the report. Method: SIGSTOP the worker
   process for 200 ms every 500 ms during the measurement window, then SIGCONT (the kernel freezes it,
   as a noisy neighbour or a GC pause would; the worker has no test hooks). Each freeze longer than a
   tick period makes the next deadline pass: an overrun in the worker's own counter.
"""

from __future__ import annotations

import os
import signal
from pathlib import Path

import pytest

from loadtest import report
from loadtest.platform import LocalPlatform, PlatformStartError
from loadtest.report import Criterion
from loadtest.runner import RunOptions, run_load
from loadtest.scenarios import StepSearch, search

CLIENTS = int(os.environ.get("LOADTEST_TEST_CLIENTS", "16"))
pytestmark = pytest.mark.timeout(180)


def test_counts_every_message() -> None:
    doc = run_load(RunOptions(clients=CLIENTS, duration=7.0, slots=CLIENTS, progress=False, seed=5))
    m = doc["messages"]
    assert doc["clients"]["served"] == CLIENTS, doc["warnings"]
    assert m["sent_total"] == m["gateway_received"]
    assert m["sent"]["hello"] == m["sent"]["join"] == CLIENTS
    assert m["received"]["welcome"] == m["received"]["assigned"] == m["received"]["left"] == CLIENTS
    assert m["received"]["state"] >= 10 * CLIENTS
    assert m["dropped"] <= 0.01 * m["received"]["state"]
    assert not doc["errors"], doc["errors"]
    assert doc["latency_ms"]["e2e_ms"]["n"] > 0 and doc["latency_ms"]["c2g_ms"]["n"] > 0
    assert doc["worker"]["ticks"] > 0
    assert set(doc["memory"]["peak_rss_bytes"]) == {"redis", "worker-0", "gateway"}
    assert "client→gateway" in report.run_markdown(doc)
    # the synthetic operators do the task: aimed at the cube, most lift it in their first episode
    assert doc["episodes"]["succeeded"] >= CLIENTS // 2, doc["episodes"]


def test_slowed_worker_shows_as_overruns() -> None:
    state = {"stopped": False}

    def freeze(platform: LocalPlatform, t: float | None) -> None:
        want = t is not None and (t % 0.5) < 0.2
        if want != state["stopped"]:
            platform.signal_worker(0, signal.SIGSTOP if want else signal.SIGCONT)
            state["stopped"] = want

    doc = run_load(RunOptions(clients=8, duration=7.0, slots=8, progress=False, seed=6), disturb=freeze)
    w = doc["worker"]
    assert w["overruns"] >= 4, w
    assert w["overrun_fraction"] > 0.05
    md = report.run_markdown(doc)
    assert f"/ {w['overruns']:.0f} (" in md


def test_a_step_whose_platform_cannot_start_is_a_failed_step_not_the_end_of_a_search(tmp_path: Path) -> None:
    """`loadtest cost` steps up until a count fails; a count at which the platform does not even start
    (a per-session baseline lost a worker at start-up at 30-36 processes; here the worker exits at
    once: a task no worker serves) is that failure, with the dead worker's last log lines, and the
    search goes on and reports the best count that ran."""
    def make(n: int) -> RunOptions:
        task = "lift" if n == 2 else "no_such_task"
        return RunOptions(clients=n, task=task, duration=3.0, slots=n, progress=False, seed=7)

    with pytest.raises(PlatformStartError) as err:  # what the CLI shows for such a run on its own
        run_load(make(3))
    assert "worker-0 (exit" in str(err.value) and "no_such_task" in str(err.value), err.value
    res = search(make, StepSearch(start=2, maximum=4), Criterion(), tmp_path, "t")
    ran = [s for s in res["steps"] if s["sessions"] == 2]
    assert ran and ran[0]["tick_p50_ms"] is not None, res  # it ran; its verdict is the machine's
    others = [s for s in res["steps"] if s["sessions"] != 2]  # 4 after a pass, 1 after a fail
    assert others and res["sustained"] in (0, 2), res
    for step in others:
        assert not step["ok"] and step["why"].startswith("the platform did not start: "), step
        assert "no_such_task" in step["error"], step
