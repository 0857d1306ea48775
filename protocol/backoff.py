"""Exponential backoff with full jitter for reconnecting to Redis (so restarts don't stampede it)."""

from __future__ import annotations

import random


class Backoff:
    """delay_n = uniform(0, min(cap, base * 2**n)); `reset()` after a success."""

    def __init__(self, base: float = 0.05, cap: float = 2.0, rng: random.Random | None = None) -> None:
        self.base, self.cap = base, cap
        self.failures = 0
        self._rng = rng or random.Random()

    def next(self) -> float:
        ceiling = min(self.cap, self.base * 2**self.failures)
        self.failures = min(self.failures + 1, 30)
        return self._rng.uniform(0.0, ceiling)

    def reset(self) -> None:
        self.failures = 0
