"""A real ``serve --log`` whose journal is deleted mid-run (issue 18, problem 2): it goes on
serving, counts the deletion in status with where the journal was restored, exits 0, and the
restored journal (and the workbook rebuilt from it) has every row published, before and after."""

from __future__ import annotations

import signal
import threading
import uuid
from pathlib import Path
from typing import Any

import openpyxl
import pytest

from segmentation.frame import Frame
from segmentation.synthetic import SceneConfig, generate_scene
from service.net.client import open_session, publish_frame, status, subscribe_detections, wait_for
from service.net.config import ZenohSettings
from service.sinks import journal_path
from service.sinks.journal import ReadReport, read_journal
from tests.service.conftest import start_service, wait_alive

FRAMES_BEFORE, FRAMES_AFTER = 5, 5
FRAME_NS = 100_000_000  # 10 fps
SEEN_TIMEOUT_S = 30.0  # a status poll sees the deletion within a few 2 s rounds


class Rows:
    """Detections received: frames and rows (a ``subscribe_detections`` callback)."""

    def __init__(self) -> None:
        self.frames: list[int] = []
        self.rows = 0
        self._lock = threading.Lock()

    def __call__(self, det: Any, _extras: object) -> None:
        with self._lock:
            self.frames.append(det.sequence)
            self.rows += len(det)


@pytest.mark.timeout(240)
def test_a_journal_deleted_mid_run_is_restored_counted_and_loses_no_row(tmp_path: Path) -> None:
    log = tmp_path / "run.xlsx"
    journal = journal_path(log)
    prefix, instance = f"t{uuid.uuid4().hex[:8]}", "deleted-log"
    proc, endpoint = start_service(prefix, instance=instance, extra=["--log", str(log)])
    scene = generate_scene(SceneConfig(n_objects=(3, 3)), seed=4)[0]
    got = Rows()
    try:
        with open_session(ZenohSettings(mode="peer", connect=(endpoint,), multicast=False)) as session:
            wait_alive(session, prefix, instance, proc)
            sub = subscribe_detections(session, got, prefix=prefix)

            def send(first: int, n: int) -> None:
                for k in range(first, first + n):
                    publish_frame(session, Frame(scene.color, scene.depth, scene.intrinsics,
                                                 scene.channel_order, timestamp_ns=k * FRAME_NS,
                                                 sequence=k, source="cam"), prefix=prefix)
                    assert wait_for(lambda k=k: k in got.frames, timeout=30)

            send(0, FRAMES_BEFORE)
            assert wait_for(lambda: journal.exists() and journal.stat().st_size > 2000, timeout=10)
            journal.unlink()
            send(FRAMES_BEFORE, FRAMES_AFTER)

            def restored() -> dict[str, Any] | None:
                info = status(session, prefix=prefix, timeout=3)
                return info[0]["sink_errors"].get(str(log)) if info else None

            assert wait_for(lambda: bool(restored()), timeout=SEEN_TIMEOUT_S, interval=0.5)
            entry = restored()
            sub.undeclare()  # type: ignore[no-untyped-call]
    finally:
        proc.send_signal(signal.SIGTERM)
        out, _ = proc.communicate(timeout=60)
    assert proc.returncode == 0, out
    assert entry is not None and entry["errors"] == 1 and entry["failing"] is False
    assert entry["last_error"] == f"the file was deleted while logging; restored at {journal}"
    assert f"{journal} was deleted while logging" in entry["notes"][0]
    assert f"log: {journal} was deleted while logging" in out  # printed at the stop
    rows = [r for r in read_journal(journal, ReadReport()) if r["kind"] == "det"]
    assert got.rows > 0 and len(rows) == got.rows
    assert sorted({r["frame"] for r in rows}) == sorted(set(got.frames)) == list(range(10))
    sheet = openpyxl.load_workbook(log, read_only=True)["Detections"]
    assert sum(1 for _ in sheet.iter_rows(min_row=2)) == got.rows
