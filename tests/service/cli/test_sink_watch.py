"""serve's watch over a real workbook log on a disk that fills and frees (issue 18, problem 1):
counted in status, told once per failure on each source's errors key, recovery shown."""

from __future__ import annotations

from pathlib import Path

import pytest

from service.cli.sink_watch import SinkWatch
from service.sinks import SinkError, SinkSettings, WorkbookSink
from service.stats import ServiceStats
from tests.service.sinks.disks import FillingDisk
from tests.service.test_sinks import dets

MANUAL = SinkSettings(sync_interval_s=60.0, rebuild_interval_s=600.0)


def test_a_filling_disk_is_counted_told_once_per_source_and_its_recovery_shown(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    disk = FillingDisk(monkeypatch)
    stats = ServiceStats()
    for source in ("cam1", "cam2"):
        stats.received(source)
    told: list[tuple[str, str]] = []
    sink = WorkbookSink(tmp_path / "run.xlsx", settings=MANUAL)
    watch = SinkWatch(sink, str(sink.path))
    watch.check(stats, lambda s, m: told.append((s, m)))
    assert stats.snapshot()["sink_errors"] == {} and told == []
    disk.fill()
    for k in range(3):
        sink.write(dets(k, [(1, "banana", 0.9, 1.0, "static")]))
        with pytest.raises(SinkError):
            sink.flush()  # a retry: each one counts
        watch.check(stats, lambda s, m: told.append((s, m)))
    entry = stats.snapshot()["sink_errors"][str(tmp_path / "run.xlsx")]
    assert entry["errors"] == 3 and entry["failing"] is True and entry["backlog_bytes"] > 0
    assert entry["last_error"] == "cannot write (No space left on device)"
    assert sorted(s for s, _ in told) == ["cam1", "cam2"]  # once each, not once per check
    assert told[0][1].startswith(f"log {tmp_path / 'run.xlsx'}: cannot write (No space left on "
                                 "device); detections are still published;")
    stats.received("cam3")  # a source that appears during the failure is told too, once
    watch.check(stats, lambda s, m: told.append((s, m)))
    assert [s for s, _ in told[2:]] == ["cam3"]
    disk.free()
    sink.flush()
    watch.check(stats, lambda s, m: told.append((s, m)))
    entry = stats.snapshot()["sink_errors"][str(tmp_path / "run.xlsx")]
    assert entry["failing"] is False and entry["backlog_bytes"] == 0 and entry["errors"] == 3
    disk.fill()  # a second failure is told again
    sink.write(dets(9, [(1, "banana", 0.9, 1.0, "static")]))
    with pytest.raises(SinkError):
        sink.flush()
    watch.check(stats, lambda s, m: told.append((s, m)))
    assert len(told) == 6
    disk.free()
    sink.close()
