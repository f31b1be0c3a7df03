"""The workbook sink on a disk that fills up (issue 18, problem 1): no write raises, every row
journaled before the failure stays readable, the rows wait and reach the journal when space
returns, and a close on a still-full disk leaves a piece that ``log recover`` rebuilds."""

from __future__ import annotations

from pathlib import Path

import openpyxl
import pytest

from service.cli import main
from service.sinks import SinkError, SinkSettings, WorkbookSink, journal_path
from service.sinks.journal import ReadReport, read_journal
from tests.service.sinks.disks import FillingDisk
from tests.service.test_sinks import dets

MANUAL = SinkSettings(sync_interval_s=60.0, rebuild_interval_s=600.0)  # synced by hand
FRAMES = 30


def frame_numbers(journal: Path) -> list[int]:
    return [r["frame"] for r in read_journal(journal, ReadReport()) if r["kind"] == "det"]


def sheet_frames(workbook: Path) -> list[int]:
    ws = openpyxl.load_workbook(workbook, read_only=True)["Detections"]
    rows = list(ws.iter_rows(values_only=True))
    return [int(r[rows[0].index("Frame No.")]) for r in rows[1:]]


def test_space_returning_resumes_the_journal_losing_nothing(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    disk = FillingDisk(monkeypatch)
    sink = WorkbookSink(tmp_path / "run.xlsx", settings=MANUAL)
    for k in range(10):
        sink.write(dets(k, [(1, "banana", 0.9, 1.0, "static")]))
    sink.flush()
    journaled = (tmp_path / "run.xlsx.journal.jsonl").read_bytes()
    disk.fill(room=40)
    for k in range(10, FRAMES):
        sink.write(dets(k, [(1, "banana", 0.9, 1.0, "static")]))  # never raises
    with pytest.raises(SinkError, match="No space left on device"):
        sink.flush()
    sink.set_totals({"frames_in": FRAMES})  # into the journal's backlog: no raise either
    assert sink.health().failing and sink.health().backlog_bytes > 0
    assert (tmp_path / "run.xlsx.journal.jsonl").read_bytes().startswith(journaled)
    disk.free()
    sink.flush()
    sink.close()
    assert frame_numbers(journal_path(tmp_path / "run.xlsx")) == list(range(FRAMES))
    assert sheet_frames(tmp_path / "run.xlsx") == list(range(FRAMES))
    assert sink.health().notes == ()


def test_closing_on_a_full_disk_leaves_a_piece_log_recover_rebuilds(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    disk = FillingDisk(monkeypatch)
    sink = WorkbookSink(tmp_path / "run.xlsx", settings=MANUAL)
    for k in range(10):
        sink.write(dets(k, [(1, "banana", 0.9, 1.0, "static")]))
    sink.flush()
    disk.fill(room=100)
    for k in range(10, FRAMES):
        sink.write(dets(k, [(1, "banana", 0.9, 1.0, "static")]))
    sink.close()  # no raise: the rest is saved beside the journal
    saved = sink._file.saved_to
    assert saved is not None and saved.name.endswith(".xlsx.journal.jsonl")
    assert f"were saved to {saved}" in sink.health().notes[0]
    kept = frame_numbers(journal_path(tmp_path / "run.xlsx"))
    rest = frame_numbers(saved)
    assert kept == list(range(10)) and kept + rest == list(range(FRAMES))  # every row somewhere
    assert main(["log", "recover", str(saved)]) == 0
    assert sheet_frames(saved.with_name(saved.name.removesuffix(".journal.jsonl"))) == rest
    assert sheet_frames(tmp_path / "run.xlsx") == kept
    assert "recovered" in capsys.readouterr().out
