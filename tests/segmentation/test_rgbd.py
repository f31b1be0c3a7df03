"""The rgbd preset on the real TUM desk frames and on scenes built to stress one feature each."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from segmentation.core.errors import ValidationError
from segmentation.evaluate import score_frame
from segmentation.frame import Frame, Intrinsics
from segmentation.measure import measure
from segmentation.plane import PlaneSettings
from segmentation.rgbd import RgbdSettings, _watershed_window, segment_rgbd
from segmentation.segment import Segmenter, SegmentSettings, segment
from segmentation.synthetic import SceneConfig, generate_scene, generate_sequence
from tests.conftest import box_iou
from tests.segmentation.desk_labels import DESK_OBJECTS


@pytest.mark.parametrize("index", [1, 2])
def test_desk_objects_each_found_with_distance(desk_frames: dict[int, Frame], index: int) -> None:
    frame = desk_frames[index]
    regions = segment(frame)
    m = measure(frame, regions)
    used: set[int] = set()
    for name, box in DESK_OBJECTS[index].items():
        ious = np.array([box_iou(box, b) for b in regions.boxes])
        j = int(np.argmax(ious))
        assert ious[j] >= 0.5, f"{name}: best box IoU {ious[j]:.2f}"
        assert j not in used, f"{name} shares its region with another object"
        used.add(j)
        x, y, w, h = box
        patch = frame.depth[y:y + h, x:x + w]
        box_median = float(np.nanmedian(np.where(patch > 0, patch, np.nan)))
        assert abs(m.depth_m[j] - box_median) <= 0.03, name
        ref = frame.intrinsics.deproject(np.array([x + w / 2]), np.array([y + h / 2]),
                                         np.array([box_median]))
        assert abs(m.distance_m[j] - float(np.linalg.norm(ref))) <= 0.03, name


def _wall_scene(*, curved: bool = False) -> Frame:
    """Two boxes in front of a wall, no table in view (camera looking straight at the wall)."""
    h, w = 240, 320
    intr = Intrinsics(262.5, 262.5, 159.5, 119.5, w, h)
    rng = np.random.default_rng(5)
    depth = np.full((h, w), 2.5, np.float32)
    if curved:  # not a plane: a bowl-shaped background
        yy, xx = np.mgrid[0:h, 0:w]
        depth = (2.5 + 0.5 * (((xx - 160) / 160.0) ** 2 + ((yy - 120) / 120.0) ** 2)).astype(np.float32)
    color = np.full((h, w, 3), (180, 190, 200), np.uint8)
    for (x0, y0, x1, y1, z, c) in ((40, 60, 120, 180, 1.6, (40, 120, 200)),
                                   (180, 80, 260, 200, 1.9, (60, 160, 60))):
        depth[y0:y1, x0:x1] = z
        color[y0:y1, x0:x1] = c
    depth += rng.normal(0, 0.003, depth.shape).astype(np.float32)
    return Frame(color, depth, intr)


@pytest.mark.parametrize("curved", [False, True])
def test_objects_in_front_of_a_wall(curved: bool) -> None:
    frame = _wall_scene(curved=curved)
    result = segment_rgbd(frame)
    assert (result.plane is None) == curved  # a flat wall is the support; a bowl is no plane
    boxes = sorted(result.regions.boxes.tolist())
    assert len(boxes) == 2, boxes
    assert box_iou(boxes[0], (40, 60, 80, 120)) > 0.8
    assert box_iou(boxes[1], (180, 80, 80, 120)) > 0.8


@pytest.mark.parametrize(("seed", "wall"), [(80, True), (9, False), (13, False), (16, False)])
def test_a_strip_of_wall_is_background_and_objects_in_a_row_are_not_a_wall(seed: int, wall: bool) -> None:
    """Scene 80 shows a 9 cm strip of the wall behind the table across the top of the image;
    in scenes 9, 13 and 16 cans and fruit stand in a row, their fronts in one vertical plane
    (but with gaps between them)."""
    frame, truth = generate_scene(SceneConfig(n_objects=(1, 8)), seed=seed)
    result = segment_rgbd(frame)
    assert result.backdrop is not None and (result.backdrop.wall is not None) == wall
    s = score_frame(result.regions.labels, len(result.regions), truth.labels, len(truth.ids))
    assert len(s.matched_truth) == len(truth.ids) == len(result.regions)  # all found, nothing else


def _table_scene(offset_x: int = 0) -> Frame:
    """A tilted table plane with two touching boxes and one black box without depth."""
    h, w = 240, 320
    intr = Intrinsics(262.5, 262.5, 159.5, 119.5, w, h)
    tilt = np.deg2rad(45.0)
    n = np.array([0.0, -np.cos(tilt), -np.sin(tilt)])  # table normal in camera frame
    d = 0.8  # camera 0.8 m above the table
    xn = (np.arange(w) - intr.cx) / intr.fx
    yn = (np.arange(h) - intr.cy) / intr.fy
    denom = n[0] * xn[None, :] + n[1] * yn[:, None] + n[2]
    depth = (-d / denom).astype(np.float32)
    rng = np.random.default_rng(2)
    color = np.clip(rng.normal(170, 6, (h, w, 3)), 0, 255).astype(np.uint8)
    def box(x0: int, y0: int, x1: int, y1: int, height: float, c: tuple[int, int, int],
            hole: bool = False) -> None:
        # a box top raised by `height`: depth shrinks by height / |n . ray| along each ray
        patch = depth[y0:y1, x0:x1]
        depth[y0:y1, x0:x1] = np.nan if hole else patch * (1 - height / d)
        color[y0:y1, x0:x1] = c
    # flat objects (no sides are rendered, so they stay low enough to count as standing)
    box(60 + offset_x, 100, 110 + offset_x, 150, 0.03, (30, 60, 160))
    box(110 + offset_x, 100, 160 + offset_x, 150, 0.075, (40, 150, 40))  # touching the first
    box(220, 150, 260, 190, 0.06, (15, 15, 15), hole=True)  # black: no depth at all
    return Frame(color, depth, intr, source="table")


def test_touching_boxes_split_and_dark_box_found_by_color() -> None:
    frame = _table_scene()
    s = RgbdSettings(min_valid_fraction=0.0)
    result = segment_rgbd(frame, settings=s)
    assert result.plane is not None and result.plane.inlier_fraction > 0.5
    boxes = sorted(result.regions.boxes.tolist())
    assert len(boxes) == 3, boxes
    assert box_iou(boxes[0], (60, 100, 50, 50)) > 0.7
    assert box_iou(boxes[1], (110, 100, 50, 50)) > 0.7
    assert box_iou(boxes[2], (220, 150, 40, 40)) > 0.7
    # with the default depth-validity filter the unmeasurable black box is dropped
    assert len(segment_rgbd(frame).regions) == 2


def test_segmenter_reuses_the_plane_between_frames() -> None:
    seg = Segmenter()
    for k in range(4):
        regions = seg(_table_scene(offset_x=3 * k))
        assert len(regions) == 2
    assert seg.plane_searches == 1 and seg.plane_reuses == 3
    assert seg.backdrop_searches == 1  # the camera held still: the wall decision is reused
    assert seg.plane("table") is not None and seg.plane("table").reused  # type: ignore[union-attr]
    seg.reset("table")
    assert seg.plane("table") is None


@pytest.mark.parametrize("reuse_frames", [15, 2, 0])
def test_segmenter_reuses_the_wall_decision_while_the_camera_holds_still(reuse_frames: int) -> None:
    cfg = SceneConfig(width=320, height=240, n_objects=(3, 5), n_frames=6, back_wall_probability=1.0)
    frames = [f for f, _ in generate_sequence(cfg, seed=1)]
    settings = SegmentSettings(rgbd=RgbdSettings(backdrop_reuse_frames=reuse_frames))
    first = segment_rgbd(frames[0], settings=settings.rgbd)
    assert first.backdrop is not None and first.backdrop.wall is not None  # a wall behind the table
    seg = Segmenter(settings)
    for f in frames:
        reused = seg(f)
        fresh = segment(f, settings=settings)  # searches the wall again
        np.testing.assert_array_equal(reused.boxes, fresh.boxes)
    assert seg.plane_reuses == 5
    assert seg.backdrop_searches == {15: 1, 2: 2, 0: 6}[reuse_frames]


def test_inputs_are_not_mutated(desk_frames: dict[int, Frame]) -> None:
    frame = desk_frames[1]
    before = (frame.color.copy(), frame.depth.copy())
    segment(frame)
    segment(frame, preset="seed")
    np.testing.assert_array_equal(frame.color, before[0])
    np.testing.assert_array_equal(frame.depth, before[1])


def test_large_frames_are_segmented_at_working_width(desk_frames: dict[int, Frame]) -> None:
    small = desk_frames[1]
    big_color = cv2.resize(small.color, (1280, 960), interpolation=cv2.INTER_LINEAR)
    big_depth = cv2.resize(small.depth, (1280, 960), interpolation=cv2.INTER_NEAREST)
    big = Frame(big_color, big_depth, small.intrinsics.scaled(1280, 960))
    regions = segment(big)
    assert regions.shape == (960, 1280)
    box = np.array(DESK_OBJECTS[1]["tape_roll"]) * 2
    assert max(box_iou(box, b) for b in regions.boxes) > 0.5


def test_settings_validation() -> None:
    with pytest.raises(ValidationError, match="min_depth_m/max_depth_m"):
        RgbdSettings(min_depth_m=3.0, max_depth_m=1.0)
    with pytest.raises(ValidationError, match="core_fraction: got 1.2"):
        RgbdSettings(core_fraction=1.2)
    with pytest.raises(ValidationError, match=r"merge_min_shared: got 2.0; accepted: 0 <= f <= 1"):
        RgbdSettings(merge_min_shared=2.0)
    with pytest.raises(ValidationError, match="merge_max_lab: got -1"):
        RgbdSettings(merge_max_lab=-1.0)
    with pytest.raises(ValidationError, match="backdrop_min_coverage: got 1.5"):
        RgbdSettings(backdrop_min_coverage=1.5)
    with pytest.raises(ValidationError, match="backdrop_reuse_frames: got -1"):
        RgbdSettings(backdrop_reuse_frames=-1)
    with pytest.raises(ValidationError, match="plane.iterations: got 0"):
        PlaneSettings(iterations=0)
    with pytest.raises(ValidationError, match="plane.backdrop_iterations: got 0"):
        PlaneSettings(backdrop_iterations=0)
    with pytest.raises(ValidationError, match="preset: got 'fancy'"):
        SegmentSettings(preset="fancy")  # type: ignore[arg-type]
    with pytest.raises(ValidationError, match="preset: got 'fancy'"):
        segment(_table_scene(), preset="fancy")


@pytest.mark.parametrize("step", [1, 2])
def test_watershed_window_gives_the_whole_frame_result(step: int) -> None:
    """The watershed run on the window only labels every pixel as the whole-frame run does."""
    frame = generate_scene(SceneConfig(width=320, height=240, n_objects=(3, 3)), seed=5)[0]
    bgr = np.ascontiguousarray(frame.bgr())
    h, w = 240 // step, 320 // step
    seeds = np.ones((h, w), np.int32)
    seeds[60 // step:90 // step, 150 // step:200 // step] = 0  # undecided band ...
    seeds[70 // step:80 // step, 160 // step:175 // step] = 2  # ... around two markers
    seeds[70 // step:80 // step, 180 // step:190 // step] = 3
    up = np.asarray(cv2.resize(seeds, (320, 240), interpolation=cv2.INTER_NEAREST), np.int32)
    whole = cv2.watershed(bgr, up.copy())
    (ys, xs), (wys, wxs) = _watershed_window(seeds, step, (240, 320))
    assert (ys.start, xs.start) == (60 // step - -(-2 // step), 150 // step - -(-2 // step))
    part = cv2.watershed(np.ascontiguousarray(bgr[wys, wxs]), np.ascontiguousarray(up[wys, wxs]))
    inside = np.zeros_like(whole)
    inside[wys, wxs] = part
    np.testing.assert_array_equal(np.where(inside > 1, inside, 0), np.where(whole > 1, whole, 0))
    assert (whole[~np.isin(np.arange(240), np.arange(wys.start, wys.stop))] <= 1).all()

