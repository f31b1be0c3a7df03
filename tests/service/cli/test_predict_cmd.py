"""``rgbd-detect predict``: a TUM folder of the real desk frames, a pair, a run folder."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import openpyxl
import pytest

from service.cli import main
from service.cli.predict_cmd import next_run_dir
from tests.conftest import DATA, DESK_DIR

INTRINSICS = "520.9,521.0,325.1,249.7"  # TUM freiburg2 (the desk frames)
FRAMES = 5


def tum_folder(root: Path, n: int = FRAMES) -> Path:
    """A TUM RGB-D folder of the real desk frame 1 seen ``n`` times at 30 Hz (a still camera)."""
    tum = root / "tum"
    (tum / "rgb").mkdir(parents=True)
    (tum / "depth").mkdir()
    rgb, depth = [], []
    for i in range(n):
        (tum / "rgb" / f"{i}.png").write_bytes((DESK_DIR / "1.png").read_bytes())
        (tum / "depth" / f"{i}.png").write_bytes((DESK_DIR / "1_depth.png").read_bytes())
        rgb.append(f"{1 + i / 30:.4f} rgb/{i}.png")
        depth.append(f"{1 + i / 30:.4f} depth/{i}.png")
    (tum / "rgb.txt").write_text("\n".join(rgb) + "\n")
    (tum / "depth.txt").write_text("\n".join(depth) + "\n")
    return tum


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    root = tmp_path_factory.mktemp("predict")
    tum = tum_folder(root)
    with pytest.MonkeyPatch.context() as mp:
        mp.chdir(root)  # the default run folder is ./runs/predict-N
        assert main(["predict", str(tum), "--json"]) == 0
    return root, root / "runs" / "predict-1"


def test_a_tum_folder_gives_pictures_detections_a_workbook_and_a_summary(
        run: tuple[Path, Path]) -> None:
    _, out = run
    assert sorted(p.name for p in (out / "frames").iterdir()) == [f"{i:06d}.jpg" for i in range(FRAMES)]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["frames"] == FRAMES and summary["rejected"] == 0
    assert summary["tracks"] >= 5 and summary["detections"] >= 5 * FRAMES
    assert all(t["state"] == "static" for t in summary["objects"])  # a still camera
    assert all(0.5 < t["last_distance_m"] < 4.0 for t in summary["objects"])
    rows = [json.loads(line) for line in (out / "detections.jsonl").read_text().splitlines()]
    last = [r for r in rows if r["frame"] == FRAMES - 1]
    assert len(rows) == summary["detections"] and len(last) >= 5
    tracked = [r for r in last if r["object"] >= 0]
    assert len(tracked) == summary["tracks"] and all(r["state"] == "static" for r in tracked)
    assert all(r["class_name"] and np.isfinite(r["distance_m"]) for r in tracked)
    wb = openpyxl.load_workbook(out / "detections.xlsx", read_only=True)
    objects = list(wb["Objects"].iter_rows(values_only=True))
    assert objects[0][:3] == ("Object No.", "Object Class", "Static/Dynamic")
    assert len(objects) - 1 == summary["tracks"]
    assert len(list(wb["Detections"].iter_rows())) - 1 == summary["detections"]
    assert "[pipeline" in (out / "config.toml").read_text()


def test_the_pictures_carry_the_labels(run: tuple[Path, Path]) -> None:
    _, out = run
    raw = cv2.imread(str(DESK_DIR / "1.png"))
    pic = cv2.imread(str(out / "frames" / f"{FRAMES - 1:06d}.jpg"))
    assert pic.shape == raw.shape
    changed = np.abs(pic.astype(np.int16) - raw.astype(np.int16)).max(axis=2) > 60
    assert changed.mean() > 0.02  # boxes, labels and the legend drawn


def test_show_every_and_no_pictures(tmp_path: Path) -> None:
    tum = tum_folder(tmp_path)
    assert main(["predict", str(tum), "--out", str(tmp_path / "a"), "--show-every", "2"]) == 0
    assert len(list((tmp_path / "a" / "frames").iterdir())) == 3  # frames 0, 2, 4
    assert main(["predict", str(tum), "--out", str(tmp_path / "b"), "--no-pictures"]) == 0
    assert list((tmp_path / "b" / "frames").iterdir()) == []
    assert (tmp_path / "b" / "detections.xlsx").is_file()


def test_a_color_depth_pair(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    pair = [str(DESK_DIR / "1.png"), str(DESK_DIR / "1_depth.png")]
    assert main(["predict", *pair, "--intrinsics", INTRINSICS, "--depth-unit", "tum",
                 "--out", str(tmp_path / "p")]) == 0
    assert "1 frames (0 rejected)" in capsys.readouterr().out
    assert len(list((tmp_path / "p" / "frames").iterdir())) == 1
    assert main(["predict", *pair, "--out", str(tmp_path / "q")]) != 0
    assert "--intrinsics is required" in capsys.readouterr().err


def test_an_unregistered_pair_is_registered_and_the_run_says_how(tmp_path: Path) -> None:
    nyu = DATA / "open3d_rgbd"
    args = ["predict", str(nyu / "NYU_color.ppm"), str(nyu / "NYU_depth.pgm"), "--depth-unit", "nyu",
            "--intrinsics", str(nyu / "nyu_color_intrinsics.json"), "--no-pictures",
            "--depth-intrinsics", str(nyu / "nyu_depth_intrinsics.json"),
            "--depth-to-color", str(nyu / "nyu_depth_to_color.json"), "--out", str(tmp_path / "r")]
    assert main(args) == 0
    saved = (tmp_path / "r" / "config.toml").read_text()
    assert "[registration]" in saved and "nyu_depth_to_color.json" in saved
    rows = (tmp_path / "r" / "detections.jsonl").read_text().splitlines()
    assert len(rows) >= 5  # one row an object: 18 here, in metres from the registered depth


def test_bad_arguments_name_what_is_accepted(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    tum = tum_folder(tmp_path)
    assert main(["predict", str(tum), "--show-every", "0", "--out", str(tmp_path / "x")]) != 0
    assert "--show-every 0: accepted: an integer >= 1" in capsys.readouterr().err
    assert main(["predict", str(tum), str(tum), str(tum)]) != 0
    assert "got 3 arguments" in capsys.readouterr().err


def test_next_run_dir_counts_up(tmp_path: Path) -> None:
    assert next_run_dir(tmp_path / "runs") == tmp_path / "runs" / "predict-1"
    for name in ("predict-1", "predict-7", "other", "predict-x"):
        (tmp_path / "runs" / name).mkdir(parents=True)
    assert next_run_dir(tmp_path / "runs") == tmp_path / "runs" / "predict-8"
