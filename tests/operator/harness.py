"""Test harness: polling, and kopf running the real handlers in its own thread and loop."""

from __future__ import annotations

import asyncio
import threading
import time
from collections.abc import Callable


def eventually(check: Callable[[], object], timeout: float = 10.0, every: float = 0.05) -> object:
    """Poll until check() is truthy (returning it), or fail with the last value seen."""
    deadline = time.monotonic() + timeout
    value: object = None
    while time.monotonic() < deadline:
        value = check()
        if value:
            return value
        time.sleep(every)
    raise AssertionError(f"condition not met within {timeout}s (last value: {value!r})")


class Operator:
    """kopf.operator() in its own thread and loop: kopf cancels every task of the loop it stops in."""

    def __init__(self, namespaces: list[str]) -> None:
        import kopf

        import cobalt_operator.handlers  # noqa: F401  (registers the handlers)

        self._stop = threading.Event()
        self._ready = threading.Event()
        self.error: BaseException | None = None

        def main() -> None:
            try:
                asyncio.run(kopf.operator(namespaces=namespaces, standalone=True,
                                          stop_flag=self._stop, ready_flag=self._ready))
            except BaseException as exc:  # surfaced by the fixture
                self.error = exc

        self._thread = threading.Thread(target=main, daemon=True, name="kopf")

    def __enter__(self) -> Operator:
        self._thread.start()
        if not self._ready.wait(15):
            raise RuntimeError(f"kopf did not start: {self.error!r}")
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(20)

