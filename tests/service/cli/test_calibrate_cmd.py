"""``rgbd-detect calibrate`` refuses what would calibrate silently wrong (issue 19): squares
given in millimetres, a ``--board`` that is only a part of the board in the images."""

from __future__ import annotations

from pathlib import Path

import pytest

from service.cli import main
from tests.segmentation.calibration.conftest import OPENCV_DIR

LEFT = str(OPENCV_DIR / "left*.jpg")
RIGHT = str(OPENCV_DIR / "right*.jpg")


def _error(argv: list[str], capsys: pytest.CaptureFixture[str]) -> str:
    assert main(argv) == 1
    out, err = capsys.readouterr()
    assert "fx " not in out  # nothing calibrated
    (line,) = err.splitlines()  # one line, no traceback
    return line


def test_squares_in_millimetres_are_refused_suggesting_metres(
        capsys: pytest.CaptureFixture[str]) -> None:
    line = _error(["calibrate", LEFT, "--board", "9x6", "--square", "25"], capsys)
    assert line == ("rgbd-detect calibrate: error: --square: got 25 (metres: squares of 25 m); "
                    "accepted: the square side in metres, e.g. --square 0.025 for 25 mm squares")


@pytest.mark.parametrize("mode", [[], ["--second", RIGHT], ["--pose", "--intrinsics",
                                                             str(OPENCV_DIR / "left_intrinsics.yml")]])
def test_a_board_one_corner_short_is_reported_not_calibrated(
        mode: list[str], tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    images = [str(OPENCV_DIR / "left01.jpg")] if "--pose" in mode else [LEFT]
    out = [] if "--pose" in mode else ["--out", str(tmp_path / "cam.yaml")]
    line = _error(["calibrate", *images, *mode, "--board", "8x6", "--square", "0.025", *out], capsys)
    assert line.startswith("rgbd-detect calibrate: error: --board 8x6: got a board of at least "
                           "9x6 inner corners in left0")
    assert line.endswith("e.g. --board 9x6 (count the corners where four squares meet, not the "
                         "squares)")
    assert not list(tmp_path.iterdir())  # no camera file written


def test_a_board_not_in_the_images_is_reported(capsys: pytest.CaptureFixture[str]) -> None:
    line = _error(["calibrate", LEFT, "--board", "10x7", "--square", "0.025"], capsys)
    assert "10x7" in line and "not found" in line
