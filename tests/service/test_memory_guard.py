"""The memory bound: MemoryGuard reads the resident set at most every check_every_s."""

from __future__ import annotations

import pytest

from segmentation.core.errors import ConfigError
from service.memory_guard import MemoryGuard, resident_mb
from service.net.config import ServiceSettings


class Fake:
    def __init__(self) -> None:
        self.now = 0.0
        self.rss: float | None = 100.0
        self.reads = 0

    def read(self) -> float | None:
        self.reads += 1
        return self.rss

    def clock(self) -> float:
        return self.now


def test_over_the_limit_is_read_at_most_every_interval() -> None:
    f = Fake()
    g = MemoryGuard(limit_mb=500, check_every_s=0.05, read=f.read, clock=f.clock)
    assert not g.over() and f.reads == 1 and g.last_mb == 100.0
    f.rss = 600.0
    assert not g.over() and f.reads == 1  # within the interval: the last answer
    f.now = 0.06
    assert g.over() and f.reads == 2
    assert g.message() == ("memory: got a resident set of 600 MB; accepted: at most "
                           "service.max_rss_mb = 500 MB (new frames are refused until the frames "
                           "waiting are served)")
    f.rss, f.now = 400.0, 0.2
    assert not g.over()


def test_no_limit_and_no_proc_never_refuse() -> None:
    f = Fake()
    f.rss = 10_000.0
    assert not MemoryGuard(limit_mb=0, check_every_s=0.05, read=f.read, clock=f.clock).over()
    assert f.reads == 0
    f.rss = None
    assert not MemoryGuard(limit_mb=1, check_every_s=0.05, read=f.read, clock=f.clock).over()


def test_the_resident_set_of_this_process() -> None:
    mb = resident_mb()
    assert mb is not None and 10 < mb < 24_000


def test_the_setting_is_validated() -> None:
    with pytest.raises(ConfigError, match=r"service.max_rss_mb: got -1; accepted: an integer >= 0"):
        ServiceSettings(max_rss_mb=-1)
    assert ServiceSettings().max_rss_mb == 1024
