"""``rgbd-detect dataset capture``: generated recordings of one object on a table, written in
our folder format, captured through the command line; the real D435 bag; the errors."""

from __future__ import annotations

import csv
import os
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from segmentation.folder_recording import write_recording
from segmentation.synthetic import GroundTruth, SceneConfig, generate_sequence
from service.cli import main
from service.cli.capture_cmd import PICKS
from training.capture import manifest_path, sheet_path
from training.capture_pick import Pick
from training.data import scan

ROOT = Path(__file__).resolve().parents[3]
BAG = ROOT / "tests" / "data" / "realsense_rosbag" / "single_depth_color_640x480.bag"
FRAMES = 30


def scene(*, moving: float, n_objects: int = 1) -> SceneConfig:
    return SceneConfig(width=320, height=240, n_frames=FRAMES, n_objects=(n_objects, n_objects),
                       moving_fraction=moving, slow_fraction=0.0, table_edge_probability=0.0,
                       back_wall_probability=0.0, distance_range=(0.6, 0.9))


def record(path: Path, cfg: SceneConfig, seed: int) -> list[GroundTruth]:
    seq = list(generate_sequence(cfg, seed=seed))
    write_recording(path, (f for f, _ in seq), fps=cfg.fps)
    return [t for _, t in seq]


@pytest.fixture(scope="module")
def recordings(tmp_path_factory: pytest.TempPathFactory) -> dict[str, tuple[Path, list[GroundTruth]]]:
    """Three objects moving on a table (seeds 1-3: a lemon, a can, another can), one still."""
    root = tmp_path_factory.mktemp("recordings")
    out = {f"moving{s}": (root / f"moving{s}", record(root / f"moving{s}", scene(moving=1.0), s))
           for s in (1, 2, 3)}
    out["still"] = (root / "still", record(root / "still", scene(moving=0.0), 1))
    return out


def capture(rec: Path, label: str, out: Path, *extra: str) -> int:
    return main(["dataset", "capture", str(rec), "--label", label, "--out", str(out), "--quiet", *extra])


def rows(out: Path, label: str) -> list[dict[str, str]]:
    with manifest_path(out, label).open(encoding="utf-8") as f:
        return list(csv.DictReader(f))


def test_picks_are_the_enum() -> None:
    assert tuple(p.value for p in Pick) == PICKS


def test_capture_of_an_object_moving_on_a_table(
        recordings: dict[str, tuple[Path, list[GroundTruth]]], tmp_path: Path,
        capsys: pytest.CaptureFixture[str]) -> None:
    rec, truth = recordings["moving1"]
    assert capture(rec, "lemon", tmp_path) == 0
    out = capsys.readouterr().out
    crops = sorted((tmp_path / "lemon").glob("*.png"))
    assert f"kept {len(crops)} crops of 'lemon' from {FRAMES} frames" in out
    assert 5 <= len(crops) < FRAMES  # near-duplicates dropped, the moving object kept
    manifest = rows(tmp_path, "lemon")
    assert sorted(r["crop"] for r in manifest) == [f"lemon/{c.name}" for c in crops]
    assert {r["recording"] for r in manifest} == {str(rec.resolve())}
    for r in manifest:
        t = truth[int(r["frame"])]
        ty, tx = np.nonzero(t.labels == 1)
        x, y, w, h = (int(r[k]) for k in ("box_x", "box_y", "box_w", "box_h"))
        assert np.mean((tx >= x) & (tx < x + w) & (ty >= y) & (ty < y + h)) > 0.9  # the object
        assert abs(float(r["distance_m"]) - t.surface_distance[0]) < 0.05
        crop = cv2.imread(str(tmp_path / r["crop"]))
        assert crop.shape[:2] == (int(r["square_side"]),) * 2
    sheet = cv2.imread(str(sheet_path(tmp_path, "lemon")))
    rows_of_thumbs = -(-len(crops) // 12)
    assert sheet.shape[0] == 22 + rows_of_thumbs * (96 + 14)  # one block of every crop


def test_a_still_object_gives_few_crops(recordings: dict[str, tuple[Path, list[GroundTruth]]],
                                        tmp_path: Path) -> None:
    assert capture(recordings["still"][0], "still", tmp_path) == 0
    assert capture(recordings["moving1"][0], "moving", tmp_path) == 0
    still, moving = len(rows(tmp_path, "still")), len(rows(tmp_path, "moving"))
    assert 1 <= still <= 3
    assert moving >= 3 * still


def test_three_captures_are_a_training_set(recordings: dict[str, tuple[Path, list[GroundTruth]]],
                                           tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    labels = ("lemon", "can", "can2")
    for label, key in zip(labels, ("moving1", "moving2", "moving3"), strict=True):
        assert capture(recordings[key][0], label, tmp_path) == 0
    assert "classes in" in capsys.readouterr().out
    index = scan(tmp_path)
    assert index.classes == tuple(sorted(labels))
    assert len(index) == sum(len(rows(tmp_path, label)) for label in labels)
    before = sorted(p.name for p in (tmp_path / "can").iterdir())
    assert capture(recordings["moving2"][0], "can", tmp_path, "--pick", "center") == 0  # again
    after = rows(tmp_path, "can")
    assert {r["pick"] for r in after} == {"center"}  # replaced, not added to
    assert sorted(p.name for p in (tmp_path / "can").iterdir()) == sorted(
        Path(r["crop"]).name for r in after)
    assert len(after) <= FRAMES and before


@pytest.mark.train
def test_train_takes_the_captures_as_they_are(
        recordings: dict[str, tuple[Path, list[GroundTruth]]], tmp_path: Path) -> None:
    pytest.importorskip("torch", reason="train needs the train extra")
    data = tmp_path / "data"
    for label, key in (("lemon", "moving1"), ("can", "moving2")):
        assert capture(recordings[key][0], label, data) == 0
    run = tmp_path / "run"
    assert main(["train", str(data), "--out", str(run), "--epochs", "2", "--patience", "2",
                 "--time-budget", "60", "--quiet"]) == 0
    from models.classifier import Classifier

    assert {"lemon", "can"} <= set(Classifier(run / "model.onnx").metadata.class_names)


@pytest.mark.parametrize(("argv", "message"), [
    (["--label", "unknown"], "--label: got 'unknown'; accepted: 1 to 64 letters"),
    (["--label", "a b"], "--label: got 'a b'; accepted:"),
    (["--label", "x", "--config", "{cfg}"], "capture.min_area_fraction: got 2.0; accepted:"),
])
def test_bad_options_are_one_line(argv: list[str], message: str, tmp_path: Path,
                                  recordings: dict[str, tuple[Path, list[GroundTruth]]],
                                  capsys: pytest.CaptureFixture[str]) -> None:
    cfg = tmp_path / "c.toml"
    cfg.write_text("[capture]\nmin_area_fraction = 2.0\n")
    argv = [a.replace("{cfg}", str(cfg)) for a in argv]
    out = tmp_path / "data"
    rc = main(["dataset", "capture", str(recordings["still"][0]), "--out", str(out), *argv])
    err = capsys.readouterr().err
    assert rc == 1
    assert err.count("\n") == 1 and message in err
    assert not out.exists()


def test_a_recording_without_the_object_is_an_error(tmp_path: Path,
                                                     capsys: pytest.CaptureFixture[str]) -> None:
    empty = tmp_path / "empty_table"
    record(empty, SceneConfig(width=320, height=240, n_frames=4, n_objects=(0, 0)), 0)
    assert capture(empty, "mug", tmp_path / "data") == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1
    assert "recording empty_table: no crop of the object in 4 frame(s) (no region" in err
    assert not (tmp_path / "data").exists()
    assert capture(tmp_path / "nowhere", "mug", tmp_path / "data") == 1
    assert "recording " in capsys.readouterr().err


@pytest.mark.skipif(not BAG.is_file(), reason=f"the D435 bag is not in {BAG.parent}")
def test_the_real_realsense_bag(tmp_path: Path) -> None:
    """In a process of its own: the capture (and the command line) load no torch."""
    code = ("import sys; from service.cli import main; "
            f"rc = main(['dataset', 'capture', {str(BAG)!r}, '--label', 'desk', "
            f"'--out', {str(tmp_path)!r}]); "
            "sys.exit(rc or (3 if 'torch' in sys.modules else 0))")
    done = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True,
                          check=False, env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert done.returncode == 0, done.stdout + done.stderr
    assert "kept 1 crops of 'desk' from 1 frames" in done.stdout
    assert "capture desk" in done.stderr  # the progress bar
    (row,) = rows(tmp_path, "desk")
    assert 0.4 < float(row["depth_m"]) < 3.0  # SOURCES.md: the scene lies 0.4-3 m away
    crop = cv2.imread(str(tmp_path / row["crop"]))
    assert crop.shape == (int(row["square_side"]), int(row["square_side"]), 3)
    assert cv2.imread(str(sheet_path(tmp_path, "desk"))) is not None
