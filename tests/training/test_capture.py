"""training.capture and capture_pick: the region pick on hand-made regions, the duplicate
filter, labels, settings, and a capture from generated frames given as a plain iterable."""

from __future__ import annotations

import csv
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from segmentation.core.errors import ConfigError, ValidationError
from segmentation.measure import Measurements
from segmentation.plane import Plane
from segmentation.regions import Regions
from segmentation.synthetic import SceneConfig, generate_sequence
from training.capture import capture, check_label, manifest_path, sheet_path
from training.capture_pick import CaptureSettings, DuplicateFilter, Pick, choose_region, support_plane
from training.config import DatasetError, load_section
from training.data import scan

ROOT = Path(__file__).resolve().parents[2]
H, W = 120, 160
TABLE = Plane((0.0, -0.8, -0.6), 0.5, 0.5)  # faces up (-y) and towards the camera


def regions_of(boxes: list[tuple[int, int, int, int]]) -> Regions:
    """Regions that fill the given boxes (later boxes drawn over earlier ones)."""
    lab = np.zeros((H, W), np.int32)
    for i, (x, y, w, h) in enumerate(boxes):
        lab[y:y + h, x:x + w] = i + 1
    return Regions.from_labels(lab, valid=None, margin=4, preset="test")


def measured(xyz: list[tuple[float, float, float]]) -> Measurements:
    p = np.asarray(xyz, np.float64).reshape(-1, 3)
    n = len(p)
    return Measurements(p[:, 2].copy(), p, np.linalg.norm(p, axis=1), np.ones(n, np.int64), np.ones(n))


# three regions: a big one off centre, a small one in the centre, a far one near the centre
BOXES = [(5, 10, 50, 60), (60, 50, 20, 20), (95, 40, 40, 40)]
XYZ = [(-0.2, 0.0, 0.9), (0.0, 0.0, 1.0), (0.1, 0.0, 0.6)]


@pytest.mark.parametrize(("pick", "expected"), [(Pick.NEAREST, 2), (Pick.LARGEST, 2), (Pick.CENTER, 1)])
def test_each_pick_chooses_its_region(pick: Pick, expected: int) -> None:
    r = regions_of(BOXES)
    k, why = choose_region(r, measured(XYZ), None, settings=CaptureSettings(pick=pick))
    assert (k, why) == (expected, "")


def test_largest_takes_only_regions_near_the_centre() -> None:
    r = regions_of(BOXES)
    s = CaptureSettings(pick=Pick.LARGEST, centre_window=1.0)
    assert choose_region(r, measured(XYZ), None, settings=s)[0] == 0  # the big one counts now
    s = CaptureSettings(pick=Pick.LARGEST, centre_window=0.05)
    assert choose_region(r, measured(XYZ), None, settings=s) == (None, "no region near the image centre")


def test_nearest_stands_on_the_support_surface() -> None:
    r = regions_of(BOXES)
    xyz = [(-0.2, -0.2, 0.9), (0.0, -0.4, 1.0), (0.1, 0.3, 0.6)]  # region 2 nearest, in the table
    heights = TABLE.signed_distance(np.asarray(xyz))
    assert heights[2] < 0.01 < min(heights[0], heights[1])
    assert choose_region(r, measured(xyz), None, settings=CaptureSettings())[0] == 2
    assert choose_region(r, measured(xyz), TABLE, settings=CaptureSettings()) == (0, "")
    assert choose_region(r, measured(xyz), TABLE, settings=CaptureSettings(min_height_m=0.15)) == (1, "")
    below = [(0.0, 0.5, 0.3)] * 3  # all under the plane
    assert choose_region(r, measured(below), TABLE, settings=CaptureSettings()) == (
        None, "no region with depth above the support")


def test_nearest_needs_depth() -> None:
    r = regions_of(BOXES)
    xyz = [(np.nan, np.nan, np.nan)] * 3
    assert choose_region(r, measured(xyz), None, settings=CaptureSettings()) == (None, "no region with depth")


def test_specks_and_regions_cut_off_by_the_border_are_never_picked() -> None:
    r = regions_of([(0, 40, 50, 50), (60, 50, 5, 5), (100, 40, 30, 30)])  # at the border, a speck, one
    xyz = [(0.0, 0.0, 0.5), (0.0, 0.0, 0.4), (0.0, 0.0, 1.5)]
    assert choose_region(r, measured(xyz), None, settings=CaptureSettings())[0] == 2
    assert choose_region(r, measured(xyz), None, settings=CaptureSettings(border_px=0))[0] == 0
    assert choose_region(r, measured(xyz), None, settings=CaptureSettings(min_area_fraction=0.0))[0] == 1
    tiny = regions_of([(60, 50, 5, 5)])
    assert choose_region(tiny, measured(xyz[:1]), None, settings=CaptureSettings()) == (
        None, "no region large enough inside the view")
    assert choose_region(Regions.empty((H, W)), measured(xyz[:0]), None,
                         settings=CaptureSettings()) == (None, "no region")


def test_a_wall_is_not_a_support() -> None:
    wall = Plane((-0.98, 0.02, -0.18), 0.36, 0.35)  # the D435 bag's plane: a wall
    assert support_plane(wall, CaptureSettings()) is None
    assert support_plane(TABLE, CaptureSettings()) is TABLE
    assert support_plane(None, CaptureSettings()) is None


def test_duplicates_need_the_same_look_box_and_depth() -> None:
    rng = np.random.default_rng(0)
    crop = rng.integers(0, 255, (40, 40, 3), dtype=np.uint8)
    f = DuplicateFilter(CaptureSettings())
    box = (10, 10, 40, 40)
    assert not f.is_duplicate(crop, box, 1.0)
    f.add(crop, box, 1.0)
    noisy = np.clip(crop.astype(np.int16) + rng.integers(-3, 4, crop.shape), 0, 255).astype(np.uint8)
    assert f.is_duplicate(noisy, (11, 10, 40, 40), 1.01)
    assert not f.is_duplicate(noisy, (30, 10, 40, 40), 1.0)  # moved half its side
    assert not f.is_duplicate(noisy, box, 1.1)  # 10 cm nearer
    assert not f.is_duplicate(255 - crop, box, 1.0)  # looks different
    assert not f.is_duplicate(crop, box, float("nan"))  # depth lost: a change
    f.add(crop, (200, 10, 40, 40), float("nan"))
    assert f.is_duplicate(crop, (200, 10, 40, 40), float("nan"))  # no depth then and now
    assert len(f) == 2


@pytest.mark.parametrize("label", ["", "unknown", ".hidden", "a/b", "mug cup", "x" * 65, "-mug"])
def test_bad_labels(label: str) -> None:
    with pytest.raises(ValidationError, match=r"--label: got .*; accepted: 1 to 64 letters"):
        check_label(label)


def test_good_labels() -> None:
    for label in ("mug", "Red_mug-2", "can.v2", "7up"):
        assert check_label(label) == label


@pytest.mark.parametrize(("field", "value"), [("min_area_fraction", 1.5), ("thumb_side", 2),
                                              ("size", 8), ("border_px", -1), ("pick", "biggest"),
                                              ("min_difference", float("nan"))])
def test_bad_settings(field: str, value: object) -> None:
    with pytest.raises(ValidationError, match=rf"capture\.{field}: got .*; accepted:"):
        CaptureSettings(**{field: value})  # type: ignore[arg-type]


def test_settings_from_toml(tmp_path: Path) -> None:
    cfg = tmp_path / "c.toml"
    cfg.write_text('[capture]\npick = "center"\nmin_difference = 3.0\n[capture.segment]\npreset = "seed"\n')
    s = load_section(CaptureSettings, cfg, "capture")
    assert (s.pick, s.min_difference, s.segment.preset.value) == (Pick.CENTER, 3.0, "seed")
    cfg.write_text('[capture]\npick = "biggest"\n')
    with pytest.raises(ConfigError, match="capture.pick: got 'biggest'; accepted"):
        load_section(CaptureSettings, cfg, "capture")


# ---------------------------------------------------------------- capture from frames
SCENE = SceneConfig(width=320, height=240, n_frames=16, n_objects=(1, 1), moving_fraction=1.0,
                    slow_fraction=0.0, table_edge_probability=0.0, back_wall_probability=0.0,
                    distance_range=(0.6, 0.9))


def test_capture_writes_crops_manifest_and_sheet(tmp_path: Path) -> None:
    seq = list(generate_sequence(SCENE, seed=2))
    r = capture((f for f, _ in seq), label="can", out_dir=tmp_path, recording="/x/rec_a", progress=False)
    assert r.frames == 16 and 3 <= r.kept <= 16 and r.kept + sum(r.skipped.values()) == 16
    crops = sorted((tmp_path / "can").glob("*.png"))
    assert len(crops) == r.kept == r.total_crops
    assert crops[0].name == "rec_a_000000.png"
    rows = list(csv.DictReader(manifest_path(tmp_path, "can").open()))
    assert [f"can/{c.name}" for c in crops] == sorted(x["crop"] for x in rows)
    for row in rows:
        truth = seq[int(row["frame"])][1]
        x, y, w, h = (int(row[k]) for k in ("box_x", "box_y", "box_w", "box_h"))
        ty, tx = np.nonzero(truth.labels == 1)  # the one object's visible pixels
        inside = np.mean((tx >= x) & (tx < x + w) & (ty >= y) & (ty < y + h))
        assert inside > 0.9, row
        assert abs(float(row["depth_m"]) - truth.surface_xyz[0, 2]) < 0.05
        assert float(row["height_m"]) > 0.01
        side = int(row["square_side"])
        assert cv2.imread(str(tmp_path / row["crop"])).shape == (side, side, 3)
    sheet = cv2.imread(str(sheet_path(tmp_path, "can")))
    assert sheet is not None and sheet.shape[0] > 96
    assert r.classes == ("can",)


def test_capture_of_nothing_writes_nothing(tmp_path: Path) -> None:
    empty = SceneConfig(width=320, height=240, n_frames=3, n_objects=(0, 0))
    with pytest.raises(DatasetError, match=r"recording empty: no crop of the object in 3 frame\(s\) "
                       r"\(no region.*\); accepted: one object in view.*try --pick largest or center"):
        capture((f for f, _ in generate_sequence(empty, seed=0)), label="x", out_dir=tmp_path,
                recording="empty", progress=False)
    assert list(tmp_path.iterdir()) == []
    with pytest.raises(DatasetError, match="no crop"):
        capture((f for f, _ in generate_sequence(empty, seed=0)), label="x", out_dir=tmp_path / "new",
                recording="empty", progress=False)
    assert not (tmp_path / "new").exists()
    with pytest.raises(DatasetError, match="recording none: no frames"):
        capture(iter(()), label="x", out_dir=tmp_path, recording="none", progress=False)


def test_a_resized_capture_and_another_recording_of_the_same_label(tmp_path: Path) -> None:
    seq = [f for f, _ in generate_sequence(SCENE, seed=2)]
    a = capture(seq, label="can", out_dir=tmp_path, recording="/one/rec", progress=False,
                settings=CaptureSettings(size=48))
    b = capture(seq[:8], label="can", out_dir=tmp_path, recording="/two/rec", progress=False)
    names = sorted(p.name for p in (tmp_path / "can").glob("*.png"))
    assert len(names) == a.kept + b.kept == b.total_crops
    assert any(n.startswith("rec-2_") for n in names)  # same name, another recording
    assert all(cv2.imread(str(tmp_path / "can" / n)).shape == (48, 48, 3)
               for n in names if n.startswith("rec_"))


def test_train_lists_only_the_class_folders(tmp_path: Path) -> None:
    for seed, label in ((2, "a"), (3, "b")):
        capture((f for f, _ in generate_sequence(SCENE, seed=seed)), label=label, out_dir=tmp_path,
                recording=label, progress=False)
    index = scan(tmp_path)
    assert index.classes == ("a", "b")
    assert all(p.startswith(("a/", "b/")) and "contact_sheet" not in p for p in index.paths)
    assert len(index) == sum(1 for _ in tmp_path.glob("*/*.png"))


def test_capture_imports_no_torch_and_no_service() -> None:
    code = ("import sys, training.capture; "
            "bad = sorted(m for m in sys.modules if m.split('.')[0] in ('torch', 'zenoh', 'service')); "
            "print(bad); sys.exit(1 if bad else 0)")
    done = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True,
                          check=False, env={"PYTHONPATH": str(ROOT), "PATH": ""})
    assert done.returncode == 0, done.stdout + done.stderr
