"""``rgbd-detect demo`` on its embedded scene: everything it writes lands under --out."""

from __future__ import annotations

import json
import tomllib
from pathlib import Path

import cv2
import openpyxl
import pytest

from service.cli import main


def test_demo_writes_frames_summary_and_config(tmp_path: Path,
                                               capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "demo"
    assert main(["demo", "--out", str(out), "--frames", "4"]) == 0
    printed = capsys.readouterr().out
    assert "published over Zenoh" in printed and "objects found" in printed
    frames = sorted((out / "frames").glob("*.png"))
    assert 1 <= len(frames) <= 4
    assert cv2.imread(str(frames[0])).shape == (480, 640, 3)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["frames_published"] == 4
    assert summary["frames_answered"] + summary["dropped"] == 4
    assert summary["box_recall"] >= 0.9
    last = summary["last_frame"]
    assert len(last) >= 4
    errors = [abs(r["distance_m"] - r["truth_distance_m"]) for r in last if r["truth_class"] != "(none)"]
    assert errors and max(errors) < 0.03
    assert "truth moved" in printed
    for r in last:  # how far each object truly moved; one that has not is never "dynamic"
        if r["truth_class"] != "(none)":
            assert r["truth_moved_m"] >= 0.0
            assert r["truth_moved_m"] > 0.01 or r["state"] != "dynamic", r
    config = tomllib.loads((out / "config.toml").read_text())
    assert config["demo"]["frames"] == 4
    assert config["service"]["pipeline"]["segment"]["preset"] == "rgbd"
    assert config["service"]["zenoh"]["multicast"] is False
    assert (out / "depth_last.png").exists()
    wb = openpyxl.load_workbook(out / "run.xlsx", read_only=True)
    assert {"Objects", "Detections", "Run"} <= set(wb.sheetnames)
    rows = list(wb["Detections"].iter_rows(values_only=True))
    wb.close()
    header = list(rows[0])
    logged = [dict(zip(header, r, strict=False)) for r in rows[1:]]
    assert len(logged) >= len(last)  # every answered frame's detections, at least the last's
    assert {d["Frame No."] for d in logged} <= set(range(4))
    classes = {r["class"] for r in last}
    assert classes <= {"apple_red_1", "banana", "box", "can", "lemon", "orange", "unknown"}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["demo"]


def test_demo_rejects_bad_frame_count(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["demo", "--out", str(tmp_path / "d"), "--frames", "0"]) == 1
    assert "--frames: got 0" in capsys.readouterr().err
