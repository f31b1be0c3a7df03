"""The service's scheduling rules without threads or a network: queries first, the oldest
frame among free sources, newest frame wins per source, finishes in frame order."""

from __future__ import annotations

import pytest

from segmentation.core.errors import ValidationError
from service.pending import Pending
from service.scheduler import Job, PrepareJob, QueryJob, Scheduler

Sched = Scheduler[str, str]  # queries and prepared frames are plain strings here


def _scheduler(*, budget_bytes: int = 1000, max_queries: int = 2) -> Sched:
    return Scheduler(budget_bytes=budget_bytes, max_queries=max_queries)


def _frame(t: int, nbytes: int = 10) -> Pending:
    return Pending(b"x" * nbytes, t)


def _prepare(job: Job[str] | None) -> PrepareJob:
    assert isinstance(job, PrepareJob)
    return job


def test_queries_come_first_oldest_first_and_are_bounded() -> None:
    s = _scheduler(max_queries=2)
    s.put_frame("cam", _frame(1))
    assert s.put_query("q1") and s.put_query("q2")
    assert not s.put_query("q3")  # max_queries wait: refused, not queued
    assert s.queries_waiting == 2
    assert s.next_job() == QueryJob("q1")
    assert s.next_job() == QueryJob("q2")
    assert _prepare(s.next_job()).source == "cam"
    assert s.next_job() is None


def test_the_oldest_frame_among_free_sources_goes_first() -> None:
    s = _scheduler()
    s.put_frame("b", _frame(20))
    s.put_frame("a", _frame(10))
    s.put_frame("c", _frame(30))
    assert [_prepare(s.next_job()).source for _ in range(3)] == ["a", "b", "c"]
    assert s.next_job() is None


def test_a_busy_source_does_not_hold_back_the_others() -> None:
    s = _scheduler()
    s.put_frame("fast", _frame(1))
    assert _prepare(s.next_job()).source == "fast"  # being prepared
    s.put_frame("fast", _frame(2))  # older than slow's frame, but its source is busy
    s.put_frame("slow", _frame(3))
    assert _prepare(s.next_job()).source == "slow"
    assert s.next_job() is None  # fast's next frame waits for its prepare to end
    ready, wake = s.prepared("fast", "fast-1")
    assert (ready, wake) == ("fast-1", True)  # finish it here; another worker may prepare the next
    job = _prepare(s.next_job())
    assert (job.source, job.frame.received_ns) == ("fast", 2)


def test_the_newest_frame_of_a_source_wins() -> None:
    s = _scheduler()
    assert s.put_frame("cam", _frame(1)) == []
    assert s.put_frame("cam", _frame(2)) == ["cam"]  # replaced one not yet started: dropped
    assert s.put_frame("cam", _frame(3)) == ["cam"]
    job = _prepare(s.next_job())
    assert job.frame.received_ns == 3 and s.next_job() is None


def test_over_the_byte_budget_other_sources_oldest_frames_go() -> None:
    s = _scheduler(budget_bytes=25)
    s.put_frame("a", _frame(1))
    s.put_frame("b", _frame(2))
    assert s.put_frame("c", _frame(3)) == ["a"]
    assert [_prepare(s.next_job()).source for _ in range(2)] == ["b", "c"]


def test_a_frame_prepared_during_its_predecessors_finish_is_parked_and_finished_next() -> None:
    s = _scheduler()
    s.put_frame("cam", _frame(1))
    _prepare(s.next_job())
    assert s.prepared("cam", "cam-1") == ("cam-1", False)  # this worker finishes frame 1
    s.put_frame("cam", _frame(2))
    _prepare(s.next_job())  # another worker prepares frame 2 meanwhile
    s.put_frame("cam", _frame(3))
    assert s.prepared("cam", "cam-2") == (None, False)  # parked: frame 1 is still finishing
    assert s.next_job() is None  # frame 3 waits: cam has a parked frame
    assert s.finished("cam") == ("cam-2", True)  # the same worker finishes frame 2 next
    assert _prepare(s.next_job()).frame.received_ns == 3
    assert s.prepared("cam", "cam-3") == (None, False)  # parked behind frame 2
    assert s.finished("cam") == ("cam-3", False)
    assert s.finished("cam") == (None, False)  # nothing parked: cam no longer finishes
    assert s.idle()


def test_a_failed_prepare_frees_the_source() -> None:
    s = _scheduler()
    s.put_frame("cam", _frame(1))
    _prepare(s.next_job())
    s.put_frame("cam", _frame(2))
    assert s.prepared("cam", None) == (None, True)  # nothing to finish; its next frame may go
    assert _prepare(s.next_job()).frame.received_ns == 2


def test_an_abandoned_finish_drops_the_frame_parked_behind_it() -> None:
    s = _scheduler()
    s.put_frame("cam", _frame(1))
    _prepare(s.next_job())
    s.prepared("cam", "cam-1")
    s.put_frame("cam", _frame(2))
    _prepare(s.next_job())
    s.prepared("cam", "cam-2")  # parked
    assert s.abandon("cam")  # frame 1's finish escaped: frame 2 is dropped, to be counted
    assert not s.abandon("cam") and s.idle()


def _two_at_once() -> Sched:
    return Scheduler(budget_bytes=1000, max_queries=2, prepares_per_source=2)


def test_two_frames_of_a_source_prepare_at_once_and_finish_in_order() -> None:
    s = _two_at_once()
    s.put_frame("cam", _frame(1))
    one = _prepare(s.next_job())
    s.put_frame("cam", _frame(2))
    two = _prepare(s.next_job())  # before frame 1's prepare ended
    s.put_frame("cam", _frame(3))
    assert (one.ticket, two.ticket) == (0, 1) and s.next_job() is None  # two in hand at most
    assert s.prepared("cam", "cam-2", two.ticket) == (None, False)  # parked: frame 1 comes first
    assert s.prepared("cam", "cam-1", one.ticket) == ("cam-1", True)  # this worker finishes 1
    three = _prepare(s.next_job())
    assert s.finished("cam") == ("cam-2", False)  # then the parked frame 2, in order
    assert s.prepared("cam", "cam-3", three.ticket) == (None, False)  # parked behind 2's finish
    assert s.finished("cam") == ("cam-3", False)
    assert s.finished("cam") == (None, False) and s.idle()


def test_a_failed_prepare_hands_the_frames_after_it_on() -> None:
    s = _two_at_once()
    s.put_frame("cam", _frame(1))
    one = _prepare(s.next_job())
    s.put_frame("cam", _frame(2))
    two = _prepare(s.next_job())
    assert s.prepared("cam", "cam-2", two.ticket) == (None, False)
    assert s.prepared("cam", None, one.ticket) == ("cam-2", False)  # 1 failed: finish 2 here
    assert s.finished("cam") == (None, False) and s.idle()


def test_an_abandoned_finish_drops_every_frame_parked_behind_it() -> None:
    s = _two_at_once()
    for t in (1, 2, 3):
        s.put_frame("cam", _frame(t))
        job = _prepare(s.next_job()) if t < 3 else None
        if t == 1:
            assert s.prepared("cam", "cam-1", 0) == ("cam-1", False)  # finishing
    assert job is None and s.prepared("cam", "cam-2", 1) == (None, True)  # parked; 3 may start
    three = _prepare(s.next_job())
    assert s.abandon("cam") == 1  # frame 1's finish escaped: 2 dropped; 3 is still preparing
    assert s.prepared("cam", "cam-3", three.ticket) == ("cam-3", False)  # finished next
    assert s.finished("cam") == (None, False) and s.idle()


def test_idle_and_stopping() -> None:
    s = _scheduler()
    assert s.idle()
    s.put_query("q")
    assert not s.idle()
    assert s.take_queries() == ["q"] and s.take_queries() == [] and s.idle()
    s.put_frame("cam", _frame(1))
    assert not s.idle()
    _prepare(s.next_job())
    assert not s.idle()  # being prepared
    s.prepared("cam", None)
    assert s.idle()


def test_bad_limits_name_the_field() -> None:
    with pytest.raises(ValidationError, match=r"max_queries: got 0; accepted: an integer >= 1"):
        _scheduler(max_queries=0)
    with pytest.raises(ValidationError, match=r"budget_bytes: got 0; accepted: an integer >= 1"):
        _scheduler(budget_bytes=0)
    with pytest.raises(ValidationError, match=r"prepares_per_source: got 0; accepted: an integer >= 1"):
        Scheduler(budget_bytes=1, max_queries=1, prepares_per_source=0)
