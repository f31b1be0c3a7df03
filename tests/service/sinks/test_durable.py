"""The durable appender on a disk that fills up and frees again (issue 18, problem 1): writers
never see the failure, the lines wait and are retried, nothing in the file is touched, and
what the disk never took is saved elsewhere at close."""

from __future__ import annotations

import logging
from pathlib import Path

import pytest

from service.sinks import SinkError
from service.sinks.durable import DurableAppender
from tests.service.sinks.disks import FillingDisk

SYNC_S = 60.0  # the tests sync by hand: the background thread must not race them
LINE = b'{"n":%d,"pad":"................................"}\n'


def lines(a: int, b: int) -> bytes:
    return b"".join(LINE % i for i in range(a, b))


def test_a_full_disk_keeps_lines_in_memory_and_resumes_where_it_stopped(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture) -> None:
    disk = FillingDisk(monkeypatch)
    f = DurableAppender(tmp_path / "log.jsonl", sync_interval_s=SYNC_S)
    f.write(lines(0, 10))
    f.sync()
    before = (tmp_path / "log.jsonl").read_bytes()
    disk.fill(room=len(LINE % 10) + 7)  # one more line and 7 bytes of the next: a partial write
    for k in range(10, 50, 10):
        f.write(lines(k, k + 10))  # never raises
        with pytest.raises(SinkError, match="No space left on device.*bytes wait in memory"):
            f.sync()
    h = f.health()
    assert h.failing and h.episodes == 1 and h.failures == 4 and h.rows_dropped == 0
    assert h.backlog_bytes == len(lines(0, 50)) - len(before) - len(LINE % 10) - 7
    on_disk = (tmp_path / "log.jsonl").read_bytes()
    assert on_disk.startswith(before) and len(on_disk) == len(before) + len(LINE % 10) + 7
    assert f.flushed_offset == len(before) + len(LINE % 10)  # whole lines only
    disk.free()
    assert f.sync() == len(lines(0, 50))
    assert not f.health().failing and f.health().backlog_bytes == 0
    f.write(lines(50, 52))
    f.close()
    assert (tmp_path / "log.jsonl").read_bytes() == lines(0, 52)  # byte for byte, none torn
    errors = [r.getMessage() for r in caplog.records if r.levelno >= logging.ERROR]
    assert len(errors) == 1 and "detection goes on" in errors[0]  # once, not per retry
    assert any("writable again after 4 failed attempt(s)" in r.getMessage() for r in caplog.records)


def test_a_full_backlog_drops_whole_lines_and_counts_them(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    disk = FillingDisk(monkeypatch)
    f = DurableAppender(tmp_path / "log.jsonl", sync_interval_s=SYNC_S,
                        backlog_bytes=len(lines(0, 5)))
    f.write(lines(0, 2))
    f.sync()
    disk.fill()
    f.write(LINE % 2)
    with pytest.raises(SinkError):
        f.sync()  # now known to fail: the backlog's limit applies
    for i in range(3, 12):
        f.write(LINE % i)
    assert f.health().rows_dropped == 5 and f.health().backlog_bytes == len(lines(2, 7))
    disk.free()
    f.close()
    assert (tmp_path / "log.jsonl").read_bytes() == lines(0, 7)


def test_close_on_a_full_disk_saves_the_rest_beside_it_with_the_preamble(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    disk = FillingDisk(monkeypatch)
    path = tmp_path / "run.csv"
    f = DurableAppender(path, sync_interval_s=SYNC_S, preamble=b"HEADER\n")
    f.write(b"HEADER\n" + lines(0, 3))
    f.sync()
    disk.fill(room=5)  # the next line is torn in the file: the saved piece has it whole
    f.write(lines(3, 8))
    f.close()  # no raise: nothing is lost
    saved = f.saved_to
    assert saved is not None and saved.parent == tmp_path
    assert saved.name.startswith("run.unsaved-") and saved.name.endswith(".csv")
    assert saved.read_bytes() == b"HEADER\n" + lines(3, 8)
    assert path.read_bytes() == b"HEADER\n" + lines(0, 3) + (LINE % 3)[:5]
    assert f.health().notes == (f"{len(b'HEADER') + 1 + len(lines(3, 8))} bytes (6 lines) that "
                                f"{path} would not take (cannot write (No space left on device)) "
                                f"were saved to {saved}",)


def test_close_raises_only_when_no_copy_could_be_saved(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    disk = FillingDisk(monkeypatch)
    f = DurableAppender(tmp_path / "log.jsonl", sync_interval_s=SYNC_S)
    disk.fill()
    f.write(lines(0, 3))

    def nowhere(target: Path, data: bytes) -> Path:
        raise OSError(28, "No space left on device")

    monkeypatch.setattr("service.sinks.durable.write_new", nowhere)
    with pytest.raises(SinkError, match=r"\(3 lines\) could not be written .* they are lost"):
        f.close()
    assert f.saved_to is None


# A log deleted, or replaced, while running (issue 18, problem 2): noticed at the next sync,
# counted, its content restored from the descriptor we still hold, and appending goes on.

def test_a_deleted_file_is_restored_at_its_path_and_appending_goes_on(
        tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    path = tmp_path / "log.jsonl"
    f = DurableAppender(path, sync_interval_s=SYNC_S)
    f.write(lines(0, 10))
    f.sync()
    path.unlink()
    f.write(lines(10, 20))  # into the deleted file's backlog, as a running service does
    f.sync()
    assert path.read_bytes() == lines(0, 20)
    h = f.health()
    assert h.failures == 1 and not h.failing and f.path == path
    assert h.last_error == f"the file was deleted while logging; restored at {path}"
    assert h.notes == (f"{path} was deleted while logging: its {len(lines(0, 10))} bytes were "
                       f"restored to {path}, and logging goes on there",)
    f.write(lines(20, 22))
    f.close()
    assert path.read_bytes() == lines(0, 22)
    assert sum("was deleted while logging" in r.getMessage() for r in caplog.records) == 1


def test_a_replaced_file_is_left_alone_and_ours_continues_beside_it(tmp_path: Path) -> None:
    path = tmp_path / "log.jsonl"
    f = DurableAppender(path, sync_interval_s=SYNC_S)
    f.write(lines(0, 5))
    f.sync()
    path.unlink()
    path.write_bytes(b"someone else's file\n")
    f.write(lines(5, 8))
    f.close()
    assert path.read_bytes() == b"someone else's file\n"
    assert f.path != path and f.path.name.startswith("log.reopened-") and f.path.parent == tmp_path
    assert f.path.read_bytes() == lines(0, 8)
    assert f"was deleted while logging: its {len(lines(0, 5))} bytes were restored to {f.path}" \
        in f.health().notes[0]  # ours was deleted; the path is another's now


def test_a_deleted_file_that_cannot_be_restored_is_retried_then_saved_whole_at_close(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    path = tmp_path / "logs" / "log.jsonl"
    f = DurableAppender(path, sync_interval_s=SYNC_S)
    f.write(lines(0, 6))
    f.sync()
    path.unlink()

    def refused(src: int, size: int, target: Path) -> int:
        raise OSError(13, "Permission denied")

    monkeypatch.setattr("service.sinks.durable.restore_copy", refused)
    f.write(lines(6, 9))
    for _ in range(2):
        with pytest.raises(SinkError, match="deleted and could not be restored.*Permission denied"):
            f.sync()
    assert f.health().failing and f.health().failures == 2 and f.health().episodes == 1
    f.close()  # the whole content, only our descriptor could still read it, saved beside
    assert f.saved_to is not None and f.saved_to.parent == path.parent
    assert f.saved_to.read_bytes() == lines(0, 9) and not path.exists()
