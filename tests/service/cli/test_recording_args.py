"""A recording whose depth is implausible for the unit it declares is warned about once, with
the file to change (issue 19)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from segmentation.folder_recording import META_NAME, write_recording
from service.cli.recording_args import check_recording_unit
from service.recording_sources import open_recording
from tests.conftest import DESK_DIR, load_desk


@pytest.fixture
def desk_recording(tmp_path: Path) -> Path:
    """Our folder format of the two TUM desk frames, correctly in millimetres."""
    write_recording(tmp_path / "desk", [load_desk(1), load_desk(2)], fps=10.0)
    return tmp_path / "desk"


def test_tum_files_in_a_millimetre_recording_are_warned_with_the_fix(
        desk_recording: Path, capsys: pytest.CaptureFixture[str]) -> None:
    for i in (0, 1):  # the raw TUM files (value / 5000) where meta.json says mm
        shutil.copyfile(DESK_DIR / f"{i + 1}_depth.png", desk_recording / "depth" / f"{i:06d}.png")
    check_recording_unit(open_recording(desk_recording), command="detect")
    (line,) = capsys.readouterr().err.splitlines()
    assert line.startswith(f"rgbd-detect detect: warning: recording {desk_recording}: read as mm "
                           "its median depth is 7.51 m")
    assert line.endswith(f'set "depth_unit": "tum" in {desk_recording / META_NAME}')
    meta = json.loads((desk_recording / META_NAME).read_text())
    (desk_recording / META_NAME).write_text(json.dumps({**meta, "depth_unit": "tum"}))
    check_recording_unit(open_recording(desk_recording), command="detect")  # the fix works
    assert capsys.readouterr().err == ""


def test_right_units_are_not_warned(desk_recording: Path, tmp_path: Path,
                                    capsys: pytest.CaptureFixture[str]) -> None:
    tum = tmp_path / "tum"
    (tum / "depth").mkdir(parents=True)
    shutil.copytree(DESK_DIR, tum / "rgb", ignore=shutil.ignore_patterns("*_depth.png"))
    shutil.copyfile(DESK_DIR / "1_depth.png", tum / "depth" / "1.png")
    (tum / "rgb.txt").write_text("1.00 rgb/1.png\n")
    (tum / "depth.txt").write_text("1.00 depth/1.png\n")
    for spec in (desk_recording, tum, "synthetic:1:2"):
        check_recording_unit(open_recording(spec), command="replay")
    assert capsys.readouterr().err == ""
