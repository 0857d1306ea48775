"""The helm-test platform check's verdicts (cobalt_operator.selfcheck.judge) and its argument."""

from __future__ import annotations

import argparse

import pytest

from cobalt_operator.selfcheck import PoolCheck, _safe, judge
from protocol.registry import PoolStatus, WorkerStatus


def _status(*alive: bool) -> PoolStatus:
    return PoolStatus(3, tuple(WorkerStatus(f"w{i}", 4, 1, a, False) for i, a in enumerate(alive)))


def test_a_pool_needs_its_min_workers_alive() -> None:
    ok, line = judge(PoolCheck("lift", "eu", 2), _status(True, False))
    assert not ok and "1 worker(s) registered, 4 slots" in line and "minWorkers=2" in line
    ok, line = judge(PoolCheck("lift", "eu", 2), _status(True, True))
    assert ok and line.endswith(": ok") and "3 queued" in line
    assert judge(PoolCheck("stack", "eu", 0), _status())[0]  # may scale to zero


def test_pool_argument_is_task_region_min() -> None:
    assert PoolCheck.parse("lift:eu:2") == PoolCheck("lift", "eu", 2)
    for bad in ("lift:eu", "lift:eu:x", "a:b:c:1"):
        with pytest.raises(argparse.ArgumentTypeError):
            PoolCheck.parse(bad)


def test_logged_urls_carry_no_password() -> None:
    assert _safe("redis://:pw@r:6379/0") == "redis://***@r:6379/0"
    assert _safe("redis+cluster://u:pw@n1:7000") == "redis+cluster://***@n1:7000"
    assert _safe("redis://r:6379/0") == "redis://r:6379/0"
