"""A page opened before any worker registered (the first seconds of `make up`, or a lab's link sent
while the cluster scales from zero) fills in by itself once a worker is up: no reload, in real
headless Chromium through the real gateway and worker."""

from __future__ import annotations

from collections.abc import Iterator

import pytest

from tests.browser.harness import chromium


@pytest.fixture(scope="module")
def platform(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory) -> Iterator[object]:
    """The gateway alone (no worker yet): the module's platform, which conftest's `browser` follows."""
    pytest.importorskip("playwright")
    chromium()
    from tests.integration.conftest import make_platform

    data = str(tmp_path_factory.mktemp("first-worker"))
    plat = make_platform(request.getfixturevalue("redis_server"), COBALT_RECORD="0", COBALT_DATA_DIR=data)
    try:
        plat.start_gateway()
        yield plat
    finally:
        plat.stop()


def test_a_page_opened_before_the_first_worker_offers_its_task_once_it_registers(
    platform: object, browser: object
) -> None:
    plat = platform
    ctx = browser.new_context()  # type: ignore[attr-defined]
    try:
        page = ctx.new_page()
        page.goto(f"{plat.http_url}/?device=keyboard")  # type: ignore[attr-defined]
        page.wait_for_function("/no tasks yet/.test(document.getElementById('join-msg').textContent)")
        page.evaluate("window.sameDocument = true")  # gone if the page reloads
        link = ctx.new_page()  # a lab's join link naming the task: it joins by itself once it can
        link.goto(f"{plat.http_url}/?device=keyboard&task=lift")  # type: ignore[attr-defined]

        plat.start_worker("w1", 2)  # type: ignore[attr-defined]
        page.wait_for_function(
            "[...document.getElementById('task').options].some((o) => o.value === 'lift')"
            " && !document.getElementById('join-btn').disabled",
            timeout=90_000,
        )
        assert page.inner_text("#join-msg") == ""
        assert page.evaluate("window.sameDocument") is True, "the page reloaded"

        page.select_option("#task", "lift")
        page.click("#join-btn")
        page.wait_for_function("window.cobalt.assigned && window.cobalt.lastState", timeout=30_000)
        assert page.evaluate("window.cobalt.assigned.task") == "lift"
        assert page.evaluate("window.cobalt.errors") == []
        link.wait_for_function("window.cobalt.assigned && window.cobalt.lastState", timeout=30_000)
        assert link.evaluate("window.cobalt.assigned.task") == "lift"
    finally:
        ctx.close()
