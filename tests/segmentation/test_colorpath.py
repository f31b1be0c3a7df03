"""The color path of the segmentation: the items of flat scenes, where depth says nothing."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from scipy import ndimage

from segmentation.colorpath import ColorPathSettings, color_regions
from segmentation.core.errors import ValidationError
from tests.conftest import DATA

COINS = DATA / "skimage_coins" / "coins.png"


def _coins(scale: float = 1.0) -> np.ndarray:
    img = cv2.imread(str(COINS), cv2.IMREAD_COLOR)
    assert img is not None, COINS
    return img if scale == 1.0 else cv2.resize(img, None, fx=scale, fy=scale, interpolation=cv2.INTER_LINEAR)


def _boxes_and_centres(labels: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """(n, 2) box sizes (w, h) and (n, 2) centres (x, y) of labels 1..n."""
    slices = ndimage.find_objects(labels, max_label=n)
    assert all(sl is not None for sl in slices), "a label 1..n is empty"
    sizes = np.array([(sl[1].stop - sl[1].start, sl[0].stop - sl[0].start) for sl in slices], float)
    centres = np.array(ndimage.center_of_mass(labels > 0, labels, range(1, n + 1)), float)[:, ::-1]
    return sizes, centres


def _rows(ys: np.ndarray, gap: float) -> list[np.ndarray]:
    """Indices of ``ys`` grouped into rows: sorted, split where consecutive values jump > gap."""
    order = np.argsort(ys)
    cuts = np.flatnonzero(np.diff(ys[order]) > gap) + 1
    return np.split(order, cuts)


@pytest.mark.parametrize("scale", [1.0, 2.5])
def test_coins_one_region_per_coin(scale: float) -> None:
    """scikit-image's 24 Greek coins (4 rows of 6) on an unevenly lit background."""
    labels, n = color_regions(_coins(scale))
    assert labels.shape == (round(303 * scale), round(384 * scale)) and labels.dtype == np.int32
    assert 22 <= n <= 26, n
    assert int(labels.max()) == n and set(np.unique(labels)) == set(range(n + 1))
    sizes, centres = _boxes_and_centres(labels, n)
    sizes, centres = sizes / scale, centres / scale
    # each region is one coin: coins are ~30-60 px across, two of them side by side are > 70
    assert sizes.max() <= 70, sizes.max(axis=0)
    assert sizes.min() >= 25, sizes.min(axis=0)
    rows = _rows(centres[:, 1], gap=30)
    assert len(rows) == 4, [np.round(centres[r, 1]) for r in rows]
    for row in rows:
        assert 5 <= len(row) <= 7, np.round(centres[row])
        assert np.ptp(centres[row, 0]) > 250, np.round(centres[row, 0])  # spread over the width


def _flat_scene(w: int = 640, h: int = 480, *, seed: int = 0, ramp: float = 30.0,
                ) -> tuple[np.ndarray, list[np.ndarray]]:
    """A textured, unevenly lit table with cards and discs darker and lighter than it (and one
    of its gray in another hue), two pairs of them touching; the items' masks."""
    rng = np.random.default_rng(seed)
    noise = cv2.GaussianBlur(rng.normal(0, 1, (h, w)).astype(np.float32), (0, 0), 2)
    noise *= 8 / noise.std()
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    light = ramp * (xx / w - 0.5) + 0.5 * ramp * (yy / h - 0.5)
    img = np.array([110, 135, 150], np.float32) + (noise + light)[..., None]
    items: list[np.ndarray] = []
    s = min(w / 640, h / 480)

    def add(mask: np.ndarray, bgr: tuple[int, int, int]) -> None:
        on = mask > 0
        img[on] = np.array(bgr, np.float32) + 0.5 * (noise[on] + light[on])[:, None]
        items.append(on)

    for (cx, cy), (cw, ch), angle, bgr in (
            ((140, 130), (150, 95), 15, (150, 60, 30)),  # dark blue card
            ((460, 110), (120, 80), -10, (235, 240, 240)),  # white card
            ((150, 350), (110, 70), 40, (100, 160, 110))):  # green card of the table's gray
        mask = np.zeros((h, w), np.uint8)
        box = cv2.boxPoints(((cx * s, cy * s), (cw * s, ch * s), angle)).astype(np.int32)
        add(cv2.fillPoly(mask, [box], 1), bgr)
    for (cx, cy), r, bgr in (
            ((330, 260), 38, (30, 30, 170)),  # red disc ...
            ((401, 264), 36, (60, 200, 230)),  # ... touching a yellow one
            ((530, 370), 30, (40, 40, 40)),  # dark disc ...
            ((584, 385), 28, (45, 45, 45)),  # ... touching one of its color
            ((330, 410), 28, (200, 200, 200))):  # light disc
        mask = np.zeros((h, w), np.uint8)
        add(cv2.circle(mask, (round(cx * s), round(cy * s)), round(r * s), 1, -1), bgr)
    return np.clip(img, 0, 255).astype(np.uint8), items


def _assert_one_region_per_item(labels: np.ndarray, items: list[np.ndarray]) -> None:
    found = []
    for i, item in enumerate(items):
        ids, counts = np.unique(labels[item], return_counts=True)
        best = ids[np.argmax(counts)]
        assert best > 0, f"item {i} not found"
        cover = counts.max() / item.sum()
        purity = np.count_nonzero(labels[item] == best) / np.count_nonzero(labels == best)
        assert cover > 0.85 and purity > 0.85, (i, cover, purity)
        found.append(best)
    assert len(set(found)) == len(items), found  # no two items share a region


@pytest.mark.parametrize(("w", "h", "ramp"), [(640, 480, 30.0), (640, 480, 80.0), (384, 303, 30.0),
                                              (1920, 1080, 30.0)])
def test_generated_flat_scene_one_region_per_item(w: int, h: int, ramp: float) -> None:
    img, items = _flat_scene(w, h, ramp=ramp)
    labels, n = color_regions(img)
    assert n == len(items)
    _assert_one_region_per_item(labels, items)


def test_blank_and_noise_images_give_nothing() -> None:
    for img in (np.full((480, 640, 3), 128, np.uint8),
                np.clip(np.random.default_rng(3).normal(120, 6, (480, 640, 3)), 0, 255).astype(np.uint8),
                np.zeros((5, 7, 3), np.uint8)):
        labels, n = color_regions(img)
        assert n == 0 and labels.shape == img.shape[:2] and labels.dtype == np.int32
        assert not labels.any()


def test_a_lighting_ramp_is_not_an_item() -> None:
    yy, xx = np.mgrid[0:480, 0:640]
    ramp = np.clip(30 + 0.25 * xx + 0.125 * yy, 0, 255)[..., None].repeat(3, axis=2).astype(np.uint8)
    assert color_regions(ramp)[1] == 0


def test_within_restricts_the_search() -> None:
    img, items = _flat_scene()
    within = np.zeros(img.shape[:2], bool)
    within[:, :300] = True  # the left part of the table
    labels, n = color_regions(img, within=within)
    assert not labels[~within].any()
    inside = [item for item in items if within[item].all()]
    outside = [item for item in items if not within[item].any()]
    assert len(inside) == 2 and len(outside) >= 4
    _assert_one_region_per_item(labels, inside)
    assert all(not labels[item].any() for item in outside)
    assert n == len(inside)
    labels, n = color_regions(img, within=np.zeros(img.shape[:2], bool))
    assert n == 0 and not labels.any()


@pytest.mark.parametrize("bad", [
    np.zeros((30, 40, 3), np.float32),  # wrong dtype
    np.zeros((30, 40), np.uint8),  # 2-D
    np.zeros((30, 40, 4), np.uint8),  # wrong channels
    np.zeros((0, 40, 3), np.uint8),  # empty
    [[0, 0, 0]],  # not an array
])
def test_bad_bgr_is_rejected(bad: object) -> None:
    with pytest.raises(ValidationError, match=r"^bgr: got .*; accepted: an \(H, W, 3\) uint8 BGR image$"):
        color_regions(bad)  # type: ignore[arg-type]


def test_bad_bgr_message_says_what_arrived() -> None:
    with pytest.raises(ValidationError, match=r"array of shape \(30, 40, 4\) and dtype uint8") as err:
        color_regions(np.zeros((30, 40, 4), np.uint8))
    assert err.value.field == "bgr"


@pytest.mark.parametrize("within", [np.ones((30, 40), np.uint8), np.ones((40, 30), bool)])
def test_bad_within_is_rejected(within: np.ndarray) -> None:
    with pytest.raises(ValidationError, match=r"^within: got array of shape .*; accepted: a bool mask"):
        color_regions(np.zeros((30, 40, 3), np.uint8), within=within)


@pytest.mark.parametrize(("field", "value"), [
    ("contrast", -1.0), ("contrast", 0.0), ("blur_fraction", 0.5), ("core_fraction", 1.0),
    ("background_passes", 2.5), ("background_passes", 0), ("work_size", 10), ("work_size", True),
    ("edge_contrast", 1.0), ("marker_growth", -0.1), ("min_area_fraction", "small"),
])
def test_bad_settings_name_the_field(field: str, value: object) -> None:
    with pytest.raises(ValidationError, match=rf"^{field}: got ") as err:
        ColorPathSettings(**{field: value})  # type: ignore[arg-type]
    assert err.value.field == field


def test_area_bounds_must_be_ordered() -> None:
    with pytest.raises(ValidationError, match="min_area_fraction/max_area_fraction"):
        ColorPathSettings(min_area_fraction=0.2, max_area_fraction=0.1)


def test_settings_are_frozen_keyword_only() -> None:
    s = ColorPathSettings(contrast=4.0)
    with pytest.raises(AttributeError):
        s.contrast = 5.0  # type: ignore[misc]
    with pytest.raises(TypeError):
        ColorPathSettings(3.0)  # type: ignore[misc]
