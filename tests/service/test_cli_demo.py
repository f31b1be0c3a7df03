"""``rgbd-detect demo`` on its embedded scene: everything it writes lands under --out."""

from __future__ import annotations

import json
import tomllib
from pathlib import Path

import cv2
import pytest

from service.cli import main


def test_demo_writes_frames_summary_and_config(tmp_path: Path,
                                               capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "demo"
    assert main(["demo", "--out", str(out), "--frames", "4"]) == 0
    printed = capsys.readouterr().out
    assert "recall" in printed and "distance error median" in printed
    frames = sorted((out / "frames").glob("*.png"))
    assert [p.name for p in frames] == [f"{i:06d}.png" for i in range(4)]
    assert cv2.imread(str(frames[0])).shape == (480, 640, 3)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["frames"] == 4
    assert summary["recall"] >= 0.9
    assert summary["distance_error_median_m"] < 0.01
    assert len(summary["last_frame"]) >= 4
    config = tomllib.loads((out / "config.toml").read_text())
    assert config["demo"]["frames"] == 4 and config["segment"]["preset"] == "rgbd"
    assert (out / "depth_last.png").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["demo"]


def test_demo_rejects_bad_frame_count(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["demo", "--out", str(tmp_path / "d"), "--frames", "0"]) == 1
    assert "--frames: got 0" in capsys.readouterr().err
