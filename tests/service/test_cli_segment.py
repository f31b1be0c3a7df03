"""The ``rgbd-detect segment`` command end to end on the real TUM desk frame."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from service.cli import main
from service.cli.segment_cmd import example_config
from tests.conftest import DESK_DIR, box_iou
from tests.segmentation.real_scenes import load_labels

ROOT = Path(__file__).resolve().parents[2]
ARGS = ["segment", "--color", str(DESK_DIR / "1.png"), "--depth", str(DESK_DIR / "1_depth.png"),
        "--intrinsics", "520.9,521.0,325.1,249.7", "--depth-unit", "tum"]


def test_json_output_has_the_documented_names(capsys: pytest.CaptureFixture[str]) -> None:
    assert main([*ARGS, "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert len(data["regions"]) >= 5
    r = data["regions"][0]
    assert set(r) == {"box", "square", "area_px", "valid_depth", "distance_m", "z_m", "xyz_m"}
    assert len(r["box"]) == 4 and len(r["square"]) == 3 and len(r["xyz_m"]) == 3
    assert 0.4 < r["z_m"] <= r["distance_m"] < 6.0


def test_annotate_writes_picture_and_effective_config(tmp_path: Path,
                                                      capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "ann.png"
    cfg = tmp_path / "in.toml"
    cfg.write_text("[segment]\npreset = 'seed'\n[measure]\nstatistic = 'trimmed_mean'\n")
    assert main([*ARGS, "--annotate", str(out), "--config", str(cfg)]) == 0
    assert "(seed preset)" in capsys.readouterr().out
    img = cv2.imread(str(out))
    assert img is not None and img.shape == (480, 640, 3)
    saved = (tmp_path / "ann.config.toml").read_text()
    assert 'preset = "seed"' in saved and 'statistic = "trimmed_mean"' in saved


def test_example_config_is_every_setting() -> None:
    example = ROOT / "docs" / "segmentation.example.toml"
    assert example.read_text() == example_config(), (
        "docs/segmentation.example.toml is out of date: regenerate it with python -c 'from "
        "service.cli.segment_cmd import example_config; print(example_config(), end=\"\")' "
        "> docs/segmentation.example.toml")


def test_example_config_loads(capsys: pytest.CaptureFixture[str]) -> None:
    assert main([*ARGS, "--config", str(ROOT / "docs" / "segmentation.example.toml")]) == 0
    assert "(rgbd preset)" in capsys.readouterr().out


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--intrinsics", "1,2,3"], "intrinsics: got '1,2,3'"),
        (["--depth-unit", "mm", "--color", "/nonexistent.png"], "nonexistent.png"),
    ],
)
def test_bad_input_is_a_clear_error(extra: list[str], message: str,
                                    capsys: pytest.CaptureFixture[str]) -> None:
    assert main([*ARGS, *extra]) == 1
    assert message in capsys.readouterr().err


def test_bad_config_names_the_setting(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    cfg = tmp_path / "bad.toml"
    cfg.write_text("[segment.rgbd]\nmin_depth_mm = 3\n")
    assert main([*ARGS, "--config", str(cfg)]) == 1
    assert "segment.rgbd.min_depth_mm: unknown setting" in capsys.readouterr().err


def test_console_script_version_and_help() -> None:
    out = subprocess.run([sys.executable, "-m", "service", "--version"], capture_output=True,
                         text=True, check=True, cwd=ROOT)
    assert out.stdout.startswith("rgbd-detect ")
    helptext = subprocess.run([sys.executable, "-m", "service", "segment", "--help"],
                              capture_output=True, text=True, check=True, cwd=ROOT).stdout
    assert "--depth-unit" in helptext and "--annotate" in helptext


def test_debug_writes_a_picture_of_every_stage(tmp_path: Path,
                                               capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "stages"
    assert main([*ARGS, "--debug", str(out)]) == 0
    assert "(rgbd preset)" in capsys.readouterr().out
    names = sorted(p.name for p in out.glob("*.png"))
    assert names == ["1_supports.png", "2_components.png", "3_foreground.png", "4_markers.png",
                     "5_pieces.png", "6_labels.png"]
    for p in out.glob("*.png"):
        img = cv2.imread(str(p))
        assert img is not None and img.shape == (480, 640, 3), p.name
    supports = cv2.imread(str(out / "1_supports.png"))
    color = cv2.resize(cv2.imread(str(DESK_DIR / "1.png")), (640, 480))
    assert float(np.abs(supports.astype(int) - color).mean()) > 5  # the surfaces are tinted
    assert 'preset = "rgbd"' in (out / "config.toml").read_text()


def test_debug_of_the_seed_preset_shows_its_labels(tmp_path: Path) -> None:
    out = tmp_path / "seed"
    assert main([*ARGS, "--preset", "seed", "--debug", str(out)]) == 0
    assert sorted(p.name for p in out.glob("*.png")) == ["6_labels.png"]


def test_debug_folder_that_cannot_be_made(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("x")
    assert main([*ARGS, "--debug", str(blocker / "sub")]) == 1
    assert "--debug" in capsys.readouterr().err


def test_tum_depth_read_as_millimetres_warns_once_with_the_fix(
        capsys: pytest.CaptureFixture[str]) -> None:
    """The default --depth-unit mm on TUM depth puts the desk at 7.5 m (issue 19)."""
    assert main([*ARGS[:-1], "mm"]) == 0
    (line,) = capsys.readouterr().err.splitlines()
    assert line.startswith("rgbd-detect segment: warning: depth ")
    assert "read as mm its median depth is 7.51 m" in line
    assert line.endswith("it would be 1.5 m: try --depth-unit tum")
    assert main(ARGS) == 0
    assert capsys.readouterr().err == ""


NYU = ROOT / "tests" / "data" / "open3d_rgbd"
NYU_ARGS = ["segment", "--color", str(NYU / "NYU_color.ppm"), "--depth", str(NYU / "NYU_depth.pgm"),
            "--depth-unit", "nyu", "--intrinsics", str(NYU / "nyu_color_intrinsics.json"), "--json"]
NYU_CAMERA = ["--depth-intrinsics", str(NYU / "nyu_depth_intrinsics.json"),
              "--depth-to-color", str(NYU / "nyu_depth_to_color.json")]


def test_unregistered_depth_is_registered_before_segmenting(capsys: pytest.CaptureFixture[str]) -> None:
    assert main([*NYU_ARGS]) == 0
    raw = json.loads(capsys.readouterr().out)["regions"]
    assert main([*NYU_ARGS, *NYU_CAMERA]) == 0
    reg = json.loads(capsys.readouterr().out)["regions"]
    labels = [o.box for o in load_labels("nyu") if not o.optional]

    def found(regions: list[dict[str, list[int]]]) -> int:
        return sum(any(box_iou(b, tuple(r["box"])) >= 0.5 for r in regions) for b in labels)

    assert found(reg) >= found(raw) + 3  # measured: 5 and 2 of the 18 labelled objects


@pytest.mark.parametrize("half", [NYU_CAMERA[:2], NYU_CAMERA[2:]])
def test_half_a_depth_camera_is_a_clear_error(half: list[str], capsys: pytest.CaptureFixture[str]) -> None:
    assert main([*NYU_ARGS, *half]) == 1
    assert "was given without --depth-" in capsys.readouterr().err


def test_depth_intrinsics_must_be_a_file(capsys: pytest.CaptureFixture[str]) -> None:
    assert main([*NYU_ARGS, "--depth-intrinsics", "500,500,320,240", *NYU_CAMERA[2:]]) == 1
    assert ("--depth-intrinsics: got '500,500,320,240'; accepted: a JSON or camera_info / OpenCV "
            "YAML file") in capsys.readouterr().err
