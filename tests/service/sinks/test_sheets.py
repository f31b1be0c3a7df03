"""The workbook as a user reads it (issue 19, workbook fixes): written from real pipeline
Detections and read back with openpyxl.  Times are Excel date-times, rows without a track
(Object No. -1, state unknown) are explained, and the Chart sheet says what is true."""

from __future__ import annotations

from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import openpyxl

from segmentation.core.settings import to_mapping
from segmentation.frame import Frame
from segmentation.synthetic import SceneConfig, generate_scene
from service.detections import Detections
from service.pipeline import Pipeline, PipelineSettings
from service.sinks import SinkSettings, WorkbookSink
from service.sinks.rows import DATETIME

T0 = 1_700_000_000_123_456_789  # 2023-11-14T22:13:20.123456789Z
FRAME_NS = 100_000_000  # 10 fps
FAST = SinkSettings(sync_interval_s=0.05, rebuild_interval_s=600.0)


def run(path: Path, settings: PipelineSettings, frames: int) -> list[Detections]:
    """``frames`` frames of one still generated scene through the real pipeline into ``path``."""
    pipeline = Pipeline(settings)
    scene = generate_scene(SceneConfig(n_objects=(3, 3)), seed=5)[0]
    out = []
    with WorkbookSink(path, settings=FAST,
                      run_info={"config": {"pipeline": to_mapping(settings)}}) as sink:
        for k in range(frames):
            frame = Frame(scene.color, scene.depth, scene.intrinsics, scene.channel_order,
                          timestamp_ns=T0 + k * FRAME_NS, sequence=k, source="cam")
            det = pipeline(frame)
            sink.write(det)
            out.append(det)
    return out


def columns(ws: Any) -> dict[str, int]:
    return {c.value: c.column for c in ws[1]}


def test_one_untracked_frame_has_date_times_a_legend_and_a_true_chart_note(tmp_path: Path) -> None:
    (det,) = run(tmp_path / "run.xlsx", PipelineSettings(classify=False), frames=1)
    assert len(det) == 3 and set(det.track_ids.tolist()) == {-1}  # not confirmed after 1 frame
    wb = openpyxl.load_workbook(tmp_path / "run.xlsx")
    ws = wb["Detections"]
    col = columns(ws)
    rows = list(ws.iter_rows(min_row=2))
    assert len(rows) == 3
    for row in rows:
        time = row[col["Time (UTC)"] - 1]
        assert time.is_date and time.number_format == DATETIME
        assert time.value == datetime(2023, 11, 14, 22, 13, 20, 123000)  # openpyxl reads ms
        assert (row[col["Object No."] - 1].value, row[col["State"] - 1].value) == (-1, "unknown")
    legend = ws.cell(1, col["Object No."]).comment
    assert legend is not None and "-1 = in no confirmed track (yet)" in legend.text
    assert "Detections only, not in Objects or Chart" in legend.text
    assert "always unknown for Object No. -1" in ws.cell(1, col["State"]).comment.text
    assert wb["Objects"].max_row == 1  # no tracked object: the header only
    note = wb["Chart"]["A1"].value
    assert "No tracked objects yet" not in note
    assert note.startswith("3 detection(s) logged, none of them in a confirmed track yet "
                           "(Object No. -1 and state unknown on the Detections sheet)")
    assert "matched in 3 frames (pipeline.tracker.confirm_hits = 3)" in note
    run_sheet = {(r[0], r[1]): r[2] for r in wb["Run"].iter_rows(min_row=2, values_only=True)}
    assert run_sheet["Session 1", "Detections without a track (Object No. -1)"] == 3
    started = run_sheet["Session 1", "Started (UTC)"]
    assert isinstance(started, datetime)
    assert abs(started.replace(tzinfo=UTC) - datetime.now(UTC)).total_seconds() < 600


def test_tracked_frames_fill_objects_and_the_chart(tmp_path: Path) -> None:
    dets = run(tmp_path / "run.xlsx", PipelineSettings(classify=False), frames=5)
    tracked = {int(i) for d in dets for i in d.track_ids if i >= 0}
    assert tracked  # confirmed from the third frame on
    wb = openpyxl.load_workbook(tmp_path / "run.xlsx")
    objects = wb["Objects"]
    col = columns(objects)
    first = objects.cell(2, col["First Seen (UTC)"])
    assert first.is_date and first.number_format == DATETIME
    assert first.value == datetime(2023, 11, 14, 22, 13, 20, 323000)  # frame 2: confirmed
    assert wb["Chart"]["A1"].value is None  # the chart is there, not a note
    assert wb["Chart"].cell(26, 1).value == "Elapsed (s)"


def test_an_empty_log_says_nothing_was_logged(tmp_path: Path) -> None:
    run(tmp_path / "run.xlsx", PipelineSettings(classify=False), frames=0)
    note = openpyxl.load_workbook(tmp_path / "run.xlsx")["Chart"]["A1"].value
    assert note.startswith("No detections logged yet")
