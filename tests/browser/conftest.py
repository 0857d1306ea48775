"""The module-scoped Chromium that the browser tests on a module-wide `platform` fixture share."""

from __future__ import annotations

from collections.abc import Iterator

import pytest

from tests.browser.harness import CHROMIUM, FLAGS


@pytest.fixture(scope="module")
def browser(platform: object) -> Iterator[object]:
    """One headless Chromium for the module, started after (and closed before) the module's platform."""
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, headless=True, args=FLAGS)
        try:
            yield b
        finally:
            b.close()
