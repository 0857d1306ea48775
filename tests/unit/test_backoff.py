import random

from protocol.backoff import Backoff


def test_delays_grow_exponentially_with_jitter_up_to_the_cap_and_reset() -> None:
    b = Backoff(base=0.1, cap=1.0, rng=random.Random(7))
    delays = [b.next() for _ in range(8)]
    ceilings = [min(1.0, 0.1 * 2**i) for i in range(8)]
    assert all(0 <= d <= c for d, c in zip(delays, ceilings, strict=True))
    assert max(delays[4:]) > 0.2  # it does grow
    b.reset()
    assert b.next() <= 0.1
