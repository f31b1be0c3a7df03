"""Frames waiting for a worker: newest wins per source, oldest first out of the byte budget."""

from __future__ import annotations

import pytest

from segmentation.core.errors import ValidationError
from service.pending import Pending, PendingFrames


def _frame(nbytes: int, t: int) -> Pending:
    return Pending(b"x" * nbytes, t)


def test_a_source_keeps_only_its_newest_frame() -> None:
    q = PendingFrames(budget_bytes=1000)
    assert q.put("a", _frame(100, 1)) == []
    assert q.put("a", _frame(120, 2)) == ["a"]  # replaced: counted as dropped
    assert len(q) == 1 and q.nbytes == 120 and q.pop("a").received_ns == 2
    assert q.nbytes == 0 and "a" not in q


def test_over_the_budget_the_oldest_other_frames_go_first() -> None:
    q = PendingFrames(budget_bytes=300)
    q.put("a", _frame(100, 1))
    q.put("b", _frame(100, 2))
    q.put("c", _frame(100, 3))
    assert q.put("d", _frame(100, 4)) == ["a"]  # 400 > 300: the oldest waiting frame goes
    assert q.put("b", _frame(250, 5)) == ["b", "c", "d"]  # b's own old frame, then c, then d
    assert [s for s, _ in q.items()] == ["b"] and q.nbytes == 250
    assert q.put("e", _frame(400, 6)) == ["b"]  # a lone frame above the budget still waits
    assert len(q) == 1 and q.nbytes == 400


def test_budget_is_validated() -> None:
    with pytest.raises(ValidationError, match="budget_bytes: got 0; accepted: an integer >= 1"):
        PendingFrames(budget_bytes=0)
