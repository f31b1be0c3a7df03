"""Detection logs: real .xlsx / .csv / .jsonl files written, then read back with openpyxl."""

from __future__ import annotations

import argparse
import csv
import json
import math
import threading
import time
import zipfile
from collections.abc import Sequence
from datetime import datetime
from pathlib import Path
from typing import Any

import numpy as np
import openpyxl
import pytest

from segmentation.core.errors import ConfigError, FormatError, ValidationError
from segmentation.synthetic import SceneConfig, generate_scene
from service.cli import log_cmds
from service.detections import Detections
from service.net.messages import detections_from_json, detections_to_json
from service.pipeline import Pipeline
from service.sinks import (
    DETECTION_HEADERS,
    DETECTION_KEYS,
    CsvSink,
    JsonlSink,
    SinkError,
    SinkSettings,
    WorkbookSink,
    build_workbook,
    journal_path,
    open_sink,
    totals_from_stats,
)
from service.sinks.journal import ReadReport, read_journal
from service.sinks.rows import excel_datetime

NAN = math.nan
T0 = 1_700_000_000_000_000_000  # 2023-11-14T22:13:20Z
DT = 100_000_000  # 10 fps
OBJECT_HEADERS = ["Object No.", "Object Class", "Static/Dynamic", "Distance (from Camera)",
                  "First Seen (UTC)", "Last Seen (UTC)", "Frames Seen", "Mean Distance (m)",
                  "Min Distance (m)", "Max Displacement (m)", "Mean Confidence", "Source", "Session"]
FAST = SinkSettings(sync_interval_s=0.05, rebuild_interval_s=0.1)


def dets(seq: int, objs: Sequence[tuple[int, str, float, float, str]], *, source: str = "cam") -> Detections:
    """One frame: objects (track id, class, score, distance, state) straight ahead at distance."""
    n = len(objs)
    dist = np.array([o[3] for o in objs], np.float64)
    return Detections(
        source=source, sequence=seq, stamp_ns=T0 + seq * DT,
        boxes=np.array([[10 * i, 20, 30 + i, 40] for i in range(n)], np.int32).reshape(n, 4),
        class_ids=np.array([0 if o[1] == "banana" else 1 for o in objs], np.int32),
        class_names=tuple(o[1] for o in objs), scores=np.array([o[2] for o in objs], np.float32),
        centers=np.stack([np.zeros(n), np.zeros(n), dist], axis=1), sizes=np.full((n, 3), 0.1),
        distances=dist, depths=dist, valid_depth=np.full(n, 0.75, np.float32),
        track_ids=np.array([o[0] for o in objs], np.int64), states=tuple(o[4] for o in objs),
        speeds=np.full(n, 0.01), displacements=np.array([0.06 if o[4] == "dynamic" else 0.01
                                                         for o in objs]))


def sample() -> Detections:
    """Three objects: fully measured, without depth (NaN), unknown class; float32 scores."""
    return Detections(
        source="robot1/head_cam", sequence=7, stamp_ns=T0 + 123,
        boxes=np.array([[301, 212, 64, 40], [10, 20, 30, 40], [0, 0, 5, 6]], np.int32),
        class_ids=np.array([1, 0, -1], np.int32), class_names=("banana", "apple_red", "unknown"),
        scores=np.array([0.93, 0.51, 0.12], np.float32),
        centers=np.array([[0.061, 0.162, 1.186], [NAN, NAN, NAN], [-0.2, 0.1, 0.9]]),
        sizes=np.array([[0.18, 0.05, 0.07], [NAN, NAN, NAN], [0.05, 0.05, 0.05]]),
        distances=np.array([1.1977, NAN, 0.93]), depths=np.array([1.186, NAN, 0.9]),
        valid_depth=np.array([0.93, 0.0, 0.5], np.float32), track_ids=np.array([3, 2**40, 5], np.int64),
        states=("static", "unknown", "dynamic"), speeds=np.array([0.0, NAN, 0.31]),
        displacements=np.array([0.004, NAN, 0.2]), frame_id="head_cam_optical")


def sheet(path: Path, title: str) -> tuple[list[str], list[dict[str, Any]]]:
    """Headers and rows (dicts by header) of one sheet."""
    wb = openpyxl.load_workbook(path, read_only=True)
    rows = list(wb[title].iter_rows(values_only=True))
    wb.close()
    headers = [str(h) for h in rows[0]]
    pad = (None,) * len(headers)  # read-only mode drops trailing empty cells
    return headers, [dict(zip(headers, (r + pad)[: len(headers)], strict=True)) for r in rows[1:]]


def same(a: Any, b: Any) -> bool:
    """Equal; floats to openpyxl's 16 significant digits; None (empty cell) = JSON null."""
    if isinstance(a, float) or isinstance(b, float):
        return a is not None and b is not None and math.isclose(a, b, rel_tol=1e-15, abs_tol=1e-300)
    return bool(a == b)


def check_rows_match_message(rows: list[dict[str, Any]], message: bytes) -> None:
    msg = json.loads(message)
    assert len(rows) == len(msg["detections"])
    pairs = {"Object No.": "id", "Class": "class_name", "Class ID": "class_id", "Confidence": "score",
             "State": "state", "Distance (m)": "distance_m", "Speed (m/s)": "speed_mps",
             "Displacement (m)": "displacement_m", "Valid Depth (fraction)": "valid_depth"}
    for row, obj in zip(rows, msg["detections"], strict=True):
        assert row["Source"] == msg["source"] and row["Frame No."] == msg["sequence"]
        assert row["Coordinate Frame"] == msg["frame_id"]
        for header, key in pairs.items():
            assert same(row[header], obj[key]), (header, row[header], obj[key])
        for axis in "xyz":
            assert same(row[f"{axis.upper()} (m)"], obj["bbox3d"]["center"][axis])
        box = obj["box2d"]
        assert [row[f"Box {k.upper()} (px)"] for k in "xywh"] == [box[k] for k in "xywh"]
        assert row["Area (px²)"] == box["w"] * box["h"]


def test_detections_sheet_equals_the_published_json(tmp_path: Path) -> None:
    message = detections_to_json(sample(), received_ns=T0, published_ns=T0 + 5)
    published, _ = detections_from_json(message)  # what a Zenoh subscriber gets
    with open_sink(tmp_path / "run.xlsx", run_info={}) as sink:
        sink.write(published)
    headers, rows = sheet(tmp_path / "run.xlsx", "Detections")
    assert headers == list(DETECTION_HEADERS)
    assert {"Distance (m)", "X (m)", "Speed (m/s)", "Box W (px)", "Area (px²)"} <= set(headers)
    check_rows_match_message(rows, message)
    assert rows[0]["Time (UTC)"] == datetime(2023, 11, 14, 22, 13, 20)  # an Excel date-time (ms)
    stamps = [r["time"] for r in read_journal(journal_path(tmp_path / "run.xlsx"), ReadReport())
              if r["kind"] == "det"]
    assert stamps[0] == "2023-11-14T22:13:20.000000123Z"  # the journal keeps the nanoseconds
    assert rows[1]["Distance (m)"] is None and rows[1]["X (m)"] is None  # NaN -> empty cell
    assert rows[0]["Confidence"] == float(np.float32(0.93))


def test_real_pipeline_run_matches_its_messages(tmp_path: Path) -> None:
    pipeline = Pipeline()
    messages = []
    info = {"model": pipeline.model_card, "config": {"classify": True}}
    with open_sink(tmp_path / "real.xlsx", run_info=info) as sink:
        for seed in (3, 4):
            frame, _ = generate_scene(SceneConfig(n_objects=(3, 5)), seed=seed)
            det = pipeline(frame)
            messages.append(detections_to_json(det, received_ns=T0, published_ns=T0))
            sink.write(det)
    _, rows = sheet(tmp_path / "real.xlsx", "Detections")
    n0 = len(json.loads(messages[0])["detections"])
    assert n0 > 0
    check_rows_match_message(rows[:n0], messages[0])
    check_rows_match_message(rows[n0:], messages[1])
    _, run = sheet(tmp_path / "real.xlsx", "Run")
    values = {r["Key"]: r["Value"] for r in run}
    assert values["model.architecture"] == pipeline.model_card["architecture"]


def test_layout_formats_table_and_chart(tmp_path: Path) -> None:
    path = tmp_path / "run.xlsx"
    with open_sink(path, run_info={}, settings=SinkSettings(chart_tracks=2)) as sink:
        for seq in range(6):  # tracks 1 and 2 in 6 frames, track 3 in 3
            objs = [(1, "banana", 0.9, 1.0 + seq / 100, "static"), (2, "apple", 0.8, 2.0, "static")]
            sink.write(dets(seq, objs + [(3, "apple", 0.7, 3.0, "static")] * (seq < 3)))
    wb = openpyxl.load_workbook(path)
    assert wb.sheetnames == ["Objects", "Detections", "Chart", "Run"]
    ws = wb["Detections"]
    assert ws.freeze_panes == "A2" and ws["A1"].font.b
    ((_, ref),) = ws.tables.items()
    assert ref == f"A1:W{1 + 15}"
    col = {c.value: c.column_letter for c in ws[1]}
    assert ws[f"{col['Distance (m)']}2"].number_format == "0.000"
    assert ws[f"{col['Area (px²)']}2"].number_format == "#,##0"
    assert ws.column_dimensions[col["Time (UTC)"]].width > ws.column_dimensions[col["State"]].width
    assert wb["Objects"]["D2"].number_format == '0.000 "m"'  # unit shown in the cell
    with zipfile.ZipFile(path) as z:
        chart = z.read("xl/charts/chart1.xml").decode()
    assert chart.count("<ser>") == 2  # the two longest tracks only
    chart_rows = list(wb["Chart"].iter_rows(min_row=26, values_only=True))
    assert chart_rows[0] == ("Elapsed (s)", "cam #1 banana (m)", "Elapsed (s)", "cam #2 apple (m)")
    assert [r[:2] for r in chart_rows[1:]] == [(seq / 10, 1.0 + seq / 100) for seq in range(6)]


def test_objects_aggregation(tmp_path: Path) -> None:
    path = tmp_path / "run.xlsx"
    frames = [
        [(1, "banana", 0.9, 1.0, "unknown"), (2, "apple", 0.5, 2.0, "static"),
         (4, "apple", 0.4, 3.0, "unknown")],
        [(1, "apple", 0.7, 1.2, "static"), (2, "apple", 0.7, NAN, "dynamic")],
        [(1, "banana", 0.8, 1.4, "static"), (2, "apple", 0.6, 2.4, "static")],
    ]
    with open_sink(path, run_info={}) as sink:
        for seq, objs in enumerate(frames):
            sink.write(dets(seq, objs))
        sink.write(dets(0, [(1, "banana", 0.9, 5.0, "static")], source="cam2"))  # same id, other camera
    headers, rows = sheet(path, "Objects")
    assert headers == OBJECT_HEADERS
    by = {(r["Source"], r["Object No."]): r for r in rows}
    assert list(by) == [("cam", 1), ("cam", 2), ("cam", 4), ("cam2", 1)]
    one, two, four = by["cam", 1], by["cam", 2], by["cam", 4]
    assert (one["Object Class"], one["Static/Dynamic"], one["Frames Seen"]) == ("banana", "Static", 3)
    assert one["Distance (from Camera)"] == 1.4  # the last measured distance
    assert one["Mean Distance (m)"] == pytest.approx(1.2) and one["Min Distance (m)"] == 1.0
    assert one["Mean Confidence"] == pytest.approx((0.9 + 0.7 + 0.8) / 3, rel=1e-6)
    assert one["First Seen (UTC)"] == datetime(2023, 11, 14, 22, 13, 20)
    assert one["Last Seen (UTC)"] == datetime(2023, 11, 14, 22, 13, 20, 200000)
    assert (two["Static/Dynamic"], two["Max Displacement (m)"]) == ("Dynamic", 0.06)
    assert two["Mean Distance (m)"] == pytest.approx(2.2)  # the NaN frame is left out
    assert two["Distance (from Camera)"] == 2.4
    assert (four["Static/Dynamic"], four["Frames Seen"]) == ("Unknown", 1)
    assert by["cam2", 1]["Distance (from Camera)"] == 5.0


def test_run_sheet(tmp_path: Path) -> None:
    path = tmp_path / "run.xlsx"
    info = {"config": {"pipeline": {"segment": {"preset": "rgbd"}, "classes": ["a", "b"]}},
            "model": {"architecture": "tiny", "input_size": 64}, "software_version": "9.9.9",
            "started_ns": T0}
    sink = open_sink(path, run_info=info)
    sink.write(dets(0, [(1, "banana", 0.9, 1.0, "static")]))
    sink.set_totals({"frames_in": 1})
    sink.close(totals_from_stats({"frames_in": 12, "frames_out": 9, "dropped": 2, "rejected": 1}))
    _, rows = sheet(path, "Run")
    values = {(r["Section"], r["Key"]): r["Value"] for r in rows}
    s1 = "Session 1"
    assert values[s1, "Started (UTC)"] == datetime(2023, 11, 14, 22, 13, 20)
    assert values[s1, "Ended (UTC)"] > datetime(2024, 1, 1)
    assert values[s1, "Software version"] == "9.9.9"
    assert [values[s1, f"Frames {k}"] for k in ("in", "processed", "dropped", "rejected")] == [12, 9, 2, 1]
    assert values[s1, "config.pipeline.segment.preset"] == "rgbd"
    assert values[s1, "config.pipeline.classes"] == '["a", "b"]'
    assert values[s1, "model.input_size"] == 64 and values["Log", "Detections"] == 1


def test_rollover_to_more_detections_sheets(tmp_path: Path) -> None:
    path = tmp_path / "big.xlsx"
    with open_sink(path, run_info={}, settings=SinkSettings(row_limit=4)) as sink:
        for seq in range(5):
            sink.write(dets(seq, [(1, "banana", 0.9, 1.0, "static"), (2, "apple", 0.5, 2.0, "static")]))
    wb = openpyxl.load_workbook(path)
    titles = [t for t in wb.sheetnames if t.startswith("Detections")]
    assert titles == ["Detections", "Detections (2)", "Detections (3)", "Detections (4)"]
    counts = [wb[t].max_row - 1 for t in titles]
    assert counts == [3, 3, 3, 1]
    assert all(wb[t]["A1"].value == "Time (UTC)" and len(wb[t].tables) == 1 for t in titles)
    frames = [wb[t].cell(row=r, column=4).value for t in titles for r in range(2, wb[t].max_row + 1)]
    assert frames == [0, 0, 1, 1, 2, 2, 3, 3, 4, 4]  # nothing lost or repeated at the seams


def test_torn_journal_line_is_ignored_and_restart_continues(tmp_path: Path) -> None:
    path = tmp_path / "run.xlsx"
    with open_sink(path, run_info={}) as sink:
        for seq in range(3):
            sink.write(dets(seq, [(1, "banana", 0.9, 1.0, "static")]))
    journal = journal_path(path)
    with journal.open("ab") as f:
        f.write(b'{"kind":"det","time":"2023-11-14T22:1')  # a crash mid-write
    report = build_workbook(journal)
    assert report.detections == 3 and report.read.torn_tail and "torn" in report.read.describe()
    with open_sink(path, run_info={}) as again:  # a restart on the same path: session 2
        assert isinstance(again, WorkbookSink) and again.continued and again.session == 2
        again.write(dets(0, [(1, "apple", 0.6, 2.0, "static")]))
    _, rows = sheet(path, "Detections")
    assert [r["Session"] for r in rows] == [1, 1, 1, 2]
    _, objects = sheet(path, "Objects")
    assert [(o["Session"], o["Object Class"]) for o in objects] == [(1, "banana"), (2, "apple")]
    assert again.last_report is not None and again.last_report.read.bad_count == 1


def test_log_recover_cli(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    parser = argparse.ArgumentParser(prog="rgbd-detect")
    log_cmds.register(parser.add_subparsers(dest="command"))
    path = tmp_path / "run.xlsx"
    with open_sink(path, run_info={}) as sink:
        sink.write(dets(0, [(1, "banana", 0.9, 1.0, "static"), (2, "apple", 0.5, 2.0, "static")]))
    out = tmp_path / "copy.xlsx"
    args = parser.parse_args(["log", "recover", str(journal_path(path)), "--out", str(out)])
    assert args.handler(args) == 0
    assert "2 detections" in capsys.readouterr().out
    assert len(sheet(out, "Detections")[1]) == 2
    path.unlink()
    args = parser.parse_args(["log", "recover", str(path)])  # the workbook's name finds its journal
    assert args.handler(args) == 0 and len(sheet(path, "Objects")[1]) == 2
    (tmp_path / "junk.jsonl").write_text("hello\nworld\n")
    args = parser.parse_args(["log", "recover", str(tmp_path / "junk.jsonl")])
    with pytest.raises(FormatError, match="not an rgbd-detect journal"):
        args.handler(args)


def test_csv_and_jsonl_have_the_detections_columns(tmp_path: Path) -> None:
    message = detections_to_json(sample(), received_ns=T0, published_ns=T0)
    det, _ = detections_from_json(message)
    for name in ("run.xlsx", "run.csv", "run.jsonl"):
        with open_sink(tmp_path / name, run_info={}) as sink:
            sink.write(det)
            sink.close({"frames_in": 1})
    _, xlsx_rows = sheet(tmp_path / "run.xlsx", "Detections")
    with (tmp_path / "run.csv").open(encoding="utf-8-sig", newline="") as f:
        reader = csv.reader(f)
        assert next(reader) == list(DETECTION_HEADERS)
        csv_rows = list(reader)
    lines = [json.loads(x) for x in (tmp_path / "run.jsonl").read_text().splitlines()]
    assert [list(x) for x in lines] == [list(DETECTION_KEYS)] * 3
    for xlsx_row, csv_row, obj in zip(xlsx_rows, csv_rows, lines, strict=True):
        for header, key, text in zip(DETECTION_HEADERS, DETECTION_KEYS, csv_row, strict=True):
            value = obj[key]
            assert same(xlsx_row[header], excel_datetime(value) if key == "time" else value), header
            assert text == ("" if value is None else str(value)), header
    run = json.loads((tmp_path / "run.csv.run.json").read_text())
    assert run["sessions"][0]["totals"] == {"frames_in": 1} and run["sessions"][0]["ended"]
    with open_sink(tmp_path / "run.csv", run_info={}) as again:
        assert isinstance(again, CsvSink) and again.session == 2
    with open_sink(tmp_path / "run.jsonl", run_info={}) as again:
        assert isinstance(again, JsonlSink) and again.session == 2


@pytest.mark.parametrize("name", ["run.xlsx", "run.csv", "run.jsonl"])
def test_written_data_reaches_the_disk_without_further_writes(tmp_path: Path, name: str) -> None:
    sink = open_sink(tmp_path / name, run_info={}, settings=FAST)
    try:
        sink.write(dets(0, [(7, "banana", 0.9, 1.0, "static")]))
        data_file = journal_path(tmp_path / name) if name.endswith(".xlsx") else tmp_path / name
        deadline = time.monotonic() + 5
        while b"banana" not in data_file.read_bytes():
            assert time.monotonic() < deadline, "not flushed by the sync thread"
            time.sleep(0.02)
        if isinstance(sink, WorkbookSink):  # and the periodic rebuild shows it too
            while len(sheet(sink.path, "Detections")[1]) < 1 if sink.path.exists() else True:
                assert time.monotonic() < deadline, "not rebuilt periodically"
                time.sleep(0.05)
    finally:
        sink.close()


def test_bad_inputs_raise_clear_errors(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match=r"unknown extension '\.xls'"):
        open_sink(tmp_path / "run.xls", run_info={})
    with pytest.raises(ValidationError, match="run_info.start_time"):
        open_sink(tmp_path / "run.csv", run_info={"start_time": 0})
    with pytest.raises(ValidationError, match="row_limit"):
        SinkSettings(row_limit=2_000_000)
    with open_sink(tmp_path / "run.xlsx", run_info={}) as sink:
        with pytest.raises(ValidationError, match="totals.frames"):
            sink.set_totals({"frames": 1})
        with pytest.raises(SinkError, match="in use by another process"):
            open_sink(tmp_path / "run.xlsx", run_info={})
    with pytest.raises(SinkError, match="closed"):
        sink.write(sample())
    for name, text in (("mine.xlsx", "not a workbook of ours"), ("mine.csv", "a,b\n1,2"),
                       ("mine.jsonl", '{"a": 1}\n')):
        (tmp_path / name).write_text(text)
        with pytest.raises(SinkError, match="choose another path"):  # never taken over
            open_sink(tmp_path / name, run_info={})
        assert (tmp_path / name).read_text() == text


def test_formula_like_text_stays_text(tmp_path: Path) -> None:
    det = sample().replace(class_names=("=HYPERLINK(1)", "a\x01b", "unknown"))
    with open_sink(tmp_path / "run.xlsx", run_info={}) as sink:
        sink.write(det)
    ws = openpyxl.load_workbook(tmp_path / "run.xlsx")["Detections"]
    assert ws["F2"].value == "=HYPERLINK(1)" and ws["F2"].data_type == "s"
    assert ws["F3"].value == "a\N{REPLACEMENT CHARACTER}b"


def test_docs_describe_every_column() -> None:
    text = (Path(__file__).resolve().parents[2] / "docs" / "logging.md").read_text(encoding="utf-8")
    for header in (*DETECTION_HEADERS, *OBJECT_HEADERS):
        assert header in text, header
    for key in DETECTION_KEYS:
        assert f"`{key}`" in text, key


def test_concurrent_writers_during_rebuilds(tmp_path: Path) -> None:
    path = tmp_path / "run.xlsx"
    frames = 150
    with open_sink(path, run_info={}, settings=FAST) as sink:
        def feed(source: str) -> None:
            for seq in range(frames):
                sink.write(dets(seq, [(1, "banana", 0.9, 1.0, "static"), (2, "apple", 0.5, 2.0, "static")],
                                source=source))
        workers = [threading.Thread(target=feed, args=(f"cam{i}",)) for i in range(4)]
        for w in workers:
            w.start()
        for w in workers:
            w.join()
    _, rows = sheet(path, "Detections")
    assert len(rows) == 4 * frames * 2
    for i in range(4):
        seqs = [r["Frame No."] for r in rows if r["Source"] == f"cam{i}"]
        assert seqs == sorted(seqs) and len(seqs) == frames * 2  # each frame's rows kept together
    _, objects = sheet(path, "Objects")
    assert sorted(o["Frames Seen"] for o in objects) == [frames] * 8
