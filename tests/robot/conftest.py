"""The robot tests' hooks: a fixture can tell whether the test it wraps failed (`request.node.failed`,
set for each run of it, reruns included)."""

from __future__ import annotations

from collections.abc import Generator

import pytest


@pytest.hookimpl(wrapper=True)
def pytest_runtest_makereport(item: pytest.Item) -> Generator[None, pytest.TestReport, pytest.TestReport]:
    report = yield
    if report.when == "setup":
        item.failed = report.failed  # type: ignore[attr-defined]
    elif report.when == "call":
        item.failed = item.failed or report.failed  # type: ignore[attr-defined]
    return report
