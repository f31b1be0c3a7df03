"""The byte budget of new sources' frames (service.net.intake_budget)."""

from __future__ import annotations

import threading

import pytest

from service.net.intake_budget import ByteBudget
from tests.service.conftest import Clock


def test_starts_full_and_refills_at_its_rate_up_to_its_capacity() -> None:
    clock = Clock()
    b = ByteBudget(rate_bytes_s=1000, capacity=3000, clock=clock)
    assert b.take(3000) and not b.take(1)
    clock.t += 0.5
    assert not b.take(501) and b.take(500)  # half a second: 500 bytes, a refusal spends nothing
    clock.t += 60
    assert b.take(3000) and not b.take(1)  # never more than the capacity


def test_a_frame_larger_than_what_is_left_waits_while_small_ones_pass() -> None:
    clock = Clock()
    b = ByteBudget(rate_bytes_s=1000, capacity=4000, clock=clock)
    assert b.take(3500)
    assert not b.take(4000)  # a big frame needs a full bucket
    assert b.take(400)  # a small one fits in what is left


def test_threads_never_spend_more_than_the_bucket_held() -> None:
    b = ByteBudget(rate_bytes_s=1e-9, capacity=10_000)  # no refill to speak of
    granted: list[int] = []

    def spend() -> None:
        for _ in range(1000):
            if b.take(7):
                granted.append(7)

    threads = [threading.Thread(target=spend) for _ in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert sum(granted) == 10_000 // 7 * 7


@pytest.mark.parametrize(("rate", "capacity"), [(0, 10), (-1, 10), (10, 0)])
def test_bad_parameters_are_refused(rate: float, capacity: int) -> None:
    with pytest.raises(ValueError, match="accepted: a rate > 0 and a capacity >= 1"):
        ByteBudget(rate_bytes_s=rate, capacity=capacity)
