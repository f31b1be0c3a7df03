"""Data folders, splits, dataset build and bad input (no torch needed)."""

from __future__ import annotations

import csv
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np
import pytest

from segmentation.core.errors import ConfigError
from training.build import build_dataset
from training.config import BuildConfig, DatasetError, TrainConfig, load_section
from training.data import fingerprint, load_images, negatives_dir, scan, source_key
from training.splits import load_split, make_split, save_split

MakeDir = Callable[..., Path]


def test_scan_and_fingerprint(shapes_dir: MakeDir) -> None:
    root = shapes_dir(per_class=4)
    index = scan(root)
    assert index.classes == ("circle", "square", "triangle") and len(index) == 12
    images = load_images(index)
    assert all(im.ndim == 3 and im.shape[2] == 3 for im in images)  # gray files become BGR
    fp = fingerprint(index)
    (root / "circle" / "circle_0.png").write_bytes((root / "square" / "square_0.png").read_bytes())
    assert fingerprint(scan(root)) != fp


def test_bad_data_folders(tmp_path: Path, shapes_dir: MakeDir) -> None:
    with pytest.raises(DatasetError, match="not found"):
        scan(tmp_path / "missing")
    (tmp_path / "flat").mkdir()
    with pytest.raises(DatasetError, match="no class sub-folders"):
        scan(tmp_path / "flat")
    one = shapes_dir("one", classes=("circle",), per_class=3)
    with pytest.raises(DatasetError, match="at least 2"):
        scan(one)
    root = shapes_dir("empty", per_class=3)
    (root / "hexagon").mkdir()
    with pytest.raises(DatasetError, match="no PNG/JPEG images: hexagon"):
        scan(root)
    (root / "hexagon").rmdir()
    (root / "unknown").mkdir()
    cv2.imwrite(str(root / "unknown" / "x.png"), np.zeros((20, 20), np.uint8))
    index = scan(root)  # unknown/ holds negatives, not a class
    assert "unknown" not in index.classes and len(index.classes) == 3
    assert negatives_dir(root) == root / "unknown"
    assert negatives_dir(one) is None


def test_unreadable_and_tiny_images(shapes_dir: MakeDir) -> None:
    root = shapes_dir(per_class=3)
    (root / "circle" / "broken.jpg").write_bytes(b"definitely not a jpeg")
    cv2.imwrite(str(root / "square" / "tiny.png"), np.zeros((5, 9, 3), np.uint8))
    with pytest.raises(DatasetError, match=r"2 unusable image\(s\): circle/broken.jpg "
                                           r"\(unreadable\), square/tiny.png \(9x5 px"):
        load_images(scan(root))


def test_split_by_source_stratified_seeded_saved(tmp_path: Path, shapes_dir: MakeDir) -> None:
    root = shapes_dir(per_class=10)
    for f in sorted((root / "circle").glob("*.png"))[:4]:  # augmented copies of some photos
        (root / "circle" / f"{f.stem}__vflip.png").write_bytes(f.read_bytes())
    index = scan(root)
    split = make_split(index, seed=1, val_fraction=0.2, test_fraction=0.2)
    sides = {s: {source_key(p)[0] for p in getattr(split, s)} for s in ("train", "val", "test")}
    assert not sides["train"] & sides["val"] and not sides["train"] & sides["test"]
    assert not sides["val"] & sides["test"]
    for cls in index.classes:  # stratified: 2 test and 2 val photos per class
        assert sum(p.startswith(cls + "/") for p in split.test) == 2
        assert sum(p.startswith(cls + "/") for p in split.val) == 2
    assert all(source_key(p)[1] is None for p in split.test + split.val)
    assert make_split(index, seed=1, val_fraction=0.2, test_fraction=0.2) == split
    assert make_split(index, seed=2, val_fraction=0.2, test_fraction=0.2) != split
    save_split(split, tmp_path / "split.json")
    assert load_split(tmp_path / "split.json") == split
    (tmp_path / "bad.json").write_text("{}")
    with pytest.raises(DatasetError, match="not an rgbd-detect split"):
        load_split(tmp_path / "bad.json")
    small = shapes_dir("small", per_class=2)
    with pytest.raises(DatasetError, match="needs at least 3"):
        make_split(scan(small), seed=0, val_fraction=0.2, test_fraction=0.2)


def test_dataset_build_manifest_sheet_and_reject_list(tmp_path: Path, shapes_dir: MakeDir) -> None:
    raw = shapes_dir("raw", per_class=4, side=120)
    (raw / "circle" / "broken.png").write_bytes(b"nope")
    cv2.imwrite(str(raw / "square" / "blank.png"), np.full((120, 120, 3), 240, np.uint8))
    out = tmp_path / "crops"
    cfg = BuildConfig(size=64, augment=True)
    report = build_dataset([raw], out, config=cfg, progress=False)
    assert report.kept == 12 and report.rejected == 2
    assert report.reasons == {"unreadable image": 1, "no region found": 1}
    rows = list(csv.DictReader((out / "manifest.csv").open()))
    assert {r["source"] for r in rows if r["status"] == "rejected"} == {
        "circle/broken.png", "square/blank.png"}
    crop = cv2.imread(str(out / "circle" / "circle_0.png"))
    assert crop is not None and crop.shape == (64, 64, 3)
    assert (out / "circle" / "circle_0__rot30.png").is_file()
    assert cv2.imread(str(out / "contact_sheet.png")) is not None
    (out / "reject.txt").write_text("# bad crops\ncircle/circle_1.png\ntriangle_2\n")
    again = build_dataset([raw], out, config=cfg, progress=False)
    assert again.kept == 10
    assert not (out / "circle" / "circle_1.png").exists()
    assert "circle/circle_1.png" in (out / "reject.txt").read_text()  # kept for the next build
    index = scan(out)
    assert len(index) == 60 and {source_key(p)[0] for p in index.paths} >= {"circle/circle_0"}


def test_dataset_build_copies_your_negatives(tmp_path: Path, shapes_dir: MakeDir) -> None:
    raw = shapes_dir("raw", per_class=3, side=120)
    (raw / "unknown" / "room").mkdir(parents=True)
    room = np.random.default_rng(0).integers(0, 255, (300, 400, 3)).astype(np.uint8)
    cv2.imwrite(str(raw / "unknown" / "room" / "kitchen.jpg"), room)
    cv2.imwrite(str(raw / "unknown" / "desk.png"), room[:100, :100])
    report = build_dataset([raw], tmp_path / "crops", config=BuildConfig(size=64), progress=False)
    assert report.negatives == 2 and set(report.classes) == {"circle", "square", "triangle"}
    out = tmp_path / "crops" / "unknown"
    assert sorted(p.name for p in out.iterdir()) == ["desk.png", "room_kitchen.jpg"]
    assert (out / "desk.png").read_bytes() == (raw / "unknown" / "desk.png").read_bytes()
    assert "unknown" not in scan(tmp_path / "crops").classes
    assert negatives_dir(tmp_path / "crops") == out


def test_dataset_build_bad_input_writes_nothing(tmp_path: Path, shapes_dir: MakeDir) -> None:
    one = shapes_dir("one", classes=("circle",), per_class=2)
    with pytest.raises(DatasetError, match="one class only"):
        build_dataset([one], tmp_path / "out1", progress=False)
    assert not (tmp_path / "out1").exists()
    raw = shapes_dir("raw2", per_class=2)
    (tmp_path / "user").mkdir()
    (tmp_path / "user" / "precious.txt").write_text("keep me")
    with pytest.raises(DatasetError, match="not a dataset build"):
        build_dataset([raw], tmp_path / "user", progress=False)
    assert (tmp_path / "user" / "precious.txt").read_text() == "keep me"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["one", "raw2", "user"]


def test_config_file_and_overrides(tmp_path: Path) -> None:
    path = tmp_path / "cfg.toml"
    path.write_text('[train]\narch = "seed"\nepochs = 3\n[train.augment]\nrotation_deg = 10.0\n')
    cfg = load_section(TrainConfig, path, "train", {"epochs": 5, "seed": None})
    assert cfg.arch.value == "seed" and cfg.epochs == 5 and cfg.augment.rotation_deg == 10.0
    assert cfg.lr == 5e-4
    path.write_text("[train]\nepoch = 3\n")
    with pytest.raises(ConfigError, match="train.epoch: unknown setting"):
        load_section(TrainConfig, path, "train")
    with pytest.raises(ConfigError, match="train.patience"):
        TrainConfig(patience=0)


def test_outline_mask_finds_the_inside_of_an_open_outline() -> None:
    from training.augment import augment
    from training.config import AugmentConfig
    from training.outline import outline_mask

    img = np.full((100, 100, 3), 255, np.uint8)
    cv2.ellipse(img, (50, 60), (35, 45), 0, 0, 360, (40, 40, 40), 1)
    img[96:] = 255  # the photo cut the fruit at its bottom: the outline is open there
    mask = outline_mask(img)
    assert mask is not None
    assert mask[60, 50] and mask[30, 50] and not mask[5, 5] and not mask[90, 5]
    assert outline_mask(np.full((50, 50, 3), 255, np.uint8)) is None
    cfg = AugmentConfig(outline_objects=True, shade_prob=1.0, background_prob=1.0)
    out = augment(img, cfg, np.random.default_rng(0))
    assert out.shape == img.shape and out.dtype == np.uint8


def _ring_cut_at_the_sides(size: int = 100) -> np.ndarray:
    """A 1-px circle outline filling a white photo, cut where it meets the left and right
    borders: two arcs, as the fruit outlines come."""
    img = np.full((size, size, 3), 255, np.uint8)
    cv2.circle(img, (size // 2, size // 2), size // 2 + 2, (0, 0, 0), 1)
    img[:, :2] = 255
    img[:, -2:] = 255
    return img


def test_an_outline_broken_in_arcs_is_cropped_whole() -> None:
    """With thicken_dark_px every stroke is the drawing's: the square holds both arcs (it
    held one arc, the one nearer the centre, and the orange outlines came out as half
    circles)."""
    from training.build import pick_square

    img = _ring_cut_at_the_sides()
    square, why = pick_square(img, BuildConfig(thicken_dark_px=2, margin_fraction=0.0))
    assert square is not None, why
    x, y, side = (int(v) for v in square)
    assert x <= 2 and x + side >= 98, square
    assert y <= 2 and y + side >= 98 and side <= 102, square


def test_a_photo_joins_only_regions_close_to_the_object() -> None:
    """Without thicken_dark_px, a region within join_gap_fraction of the central one is part of
    the object, one farther away is not."""
    from training.build import pick_square

    img = np.full((200, 200, 3), 255, np.uint8)
    cv2.rectangle(img, (60, 60), (139, 99), (30, 30, 30), -1)  # the object, in the centre
    cv2.rectangle(img, (60, 104), (139, 139), (30, 30, 30), -1)  # its other half, 4 px below
    cv2.rectangle(img, (170, 170), (195, 195), (30, 30, 30), -1)  # something else, far off
    cfg = BuildConfig(margin_fraction=0.0, join_gap_fraction=0.05)
    square, why = pick_square(img, cfg)
    assert square is not None, why
    x, y, side = (int(v) for v in square)
    assert y <= 62 and y + side >= 138 and x + side < 170, square  # both halves, not the far one
    alone, _ = pick_square(img, BuildConfig(margin_fraction=0.0, join_gap_fraction=0.0))
    assert alone is not None and int(alone[1]) + int(alone[2]) < 138  # 0: the upper half alone
