"""``rgbd-detect calibrate``: one camera, two cameras and a pose, with their files and report images."""

from __future__ import annotations

import argparse
import json
from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np
import pytest

from segmentation.calibration import read_extrinsic
from segmentation.core.errors import RgbdDetectError
from segmentation.loaders import read_intrinsics
from service.cli import calibrate_cmd
from tests.segmentation.calibration.conftest import OPENCV_DIR

LEFT = str(OPENCV_DIR / "left*.jpg")
RIGHT = str(OPENCV_DIR / "right*.jpg")
BOARD = ["--board", "9x6", "--square", "0.025"]


def run(argv: Sequence[str]) -> int:
    """What ``service.cli.main`` does with the calibrate command registered."""
    parser = argparse.ArgumentParser(prog="rgbd-detect")
    calibrate_cmd.register(parser.add_subparsers(dest="command"))
    args = parser.parse_args(list(argv))
    try:
        return int(args.handler(args))
    except RgbdDetectError as err:
        print(f"rgbd-detect {args.command}: error: {err}")
        return 1


def test_one_camera_files_and_report(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out, report = tmp_path / "left.yaml", tmp_path / "report"
    argv = ["calibrate", LEFT, *BOARD, "--fix-aspect-ratio", "--out", str(out), "--report", str(report)]
    assert run(argv) == 0
    text = capsys.readouterr().out
    assert "fx 536.100" in text
    assert "left02.jpg   OUTLIER" in text
    for path in (out, tmp_path / "left.opencv.yaml"):
        intr = read_intrinsics(path)
        assert intr.fx == pytest.approx(536.10, abs=0.01)
        assert (intr.width, intr.height) == (640, 480)
    chart = cv2.imread(str(report / "reprojection_errors.png"))
    preview = cv2.imread(str(report / "undistorted.png"))
    assert chart is not None and chart.shape[0] == 360
    assert preview is not None and preview.shape == (480, 1280, 3)
    summary = json.loads((report / "calibration.json").read_text())
    assert len(summary["views"]) == 13
    assert [v["image"][-10:] for v in summary["views"] if v["outlier"]] == ["left02.jpg"]
    assert summary["rms_px"] == pytest.approx(0.408, abs=0.001)


def test_json_and_drop_outliers(capsys: pytest.CaptureFixture[str]) -> None:
    assert run(["calibrate", LEFT, *BOARD, "--drop-outliers", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["mode"] == "camera"
    assert len(doc["views"]) == 12
    assert doc["dropped"][0].endswith("left02.jpg")
    assert doc["written"] == []


def test_two_cameras(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    ext, report = tmp_path / "left_right.json", tmp_path / "report"
    argv = ["calibrate", LEFT, "--second", RIGHT, *BOARD, "--fix-aspect-ratio", "--subpix-window", "5",
            "--out", str(tmp_path / "l.yaml"), "--second-out", str(tmp_path / "r.yaml"),
            "--extrinsic", str(ext), "--report", str(report)]
    assert run(argv) == 0
    text = capsys.readouterr().out
    assert "left + right: 13 pairs" in text
    e = read_extrinsic(ext)
    assert (e.source, e.target) == ("left", "right")
    assert e.translation[0] == pytest.approx(-0.083, abs=0.002)
    assert e.metadata["max_row_error_px"] <= 1.0
    right = read_intrinsics(tmp_path / "r.yaml")
    assert right.fx == pytest.approx(536.77, abs=0.05)
    fs = cv2.FileStorage(str(tmp_path / "r.yaml"), cv2.FILE_STORAGE_READ)
    p = np.array([fs.getNode("projection_matrix").getNode("data").at(i).real() for i in range(12)])
    fs.release()
    assert p[3] < 0  # rectified right projection: P2[0, 3] = -fx * baseline
    rectified = cv2.imread(str(report / "rectified.png"))
    assert rectified is not None and rectified.shape == (480, 1280, 3)
    assert len(json.loads((report / "stereo.json").read_text())["pairs"]) == 13


def test_pose(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    cam = tmp_path / "left.yaml"
    assert run(["calibrate", LEFT, *BOARD, "--out", str(cam)]) == 0
    pose = tmp_path / "pose.json"
    argv = ["calibrate", str(OPENCV_DIR / "left01.jpg"), "--pose", "--intrinsics", str(cam), *BOARD,
            "--extrinsic", str(pose), "--report", str(tmp_path / "r")]
    assert run(argv) == 0
    assert "camera_to_world" in capsys.readouterr().out
    m = np.array(json.loads(pose.read_text())["camera_to_world"])
    assert m.shape == (4, 4) and m[2, 3] > 0  # z up: the camera is above the board
    assert cv2.imread(str(tmp_path / "r" / "pose.png")) is not None


@pytest.mark.parametrize(("argv", "message"), [
    (["--pose"], "--pose: got no --intrinsics"),
    (["--extrinsic", "x.json"], "--extrinsic: got given without --second or --pose"),
    (["--board", "9by6"], "board: got '9by6'"),
    (["--pose", "--intrinsics", "x.yaml", "--second", RIGHT], "--pose: got --second"),
])
def test_option_errors(argv: list[str], message: str, capsys: pytest.CaptureFixture[str]) -> None:
    base = ["calibrate", LEFT, "--board", "9x6", "--square", "0.025"]
    assert run(base + argv) == 1
    assert message in capsys.readouterr().out


def test_board_not_found_exit_code(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    blank = tmp_path / "blank.png"
    cv2.imwrite(str(blank), np.full((120, 160), 255, np.uint8))
    assert run(["calibrate", str(blank), *BOARD]) == 1
    assert "9x6 board: got not found in any of the 1 images" in capsys.readouterr().out
