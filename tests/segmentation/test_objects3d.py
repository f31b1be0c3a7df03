"""Objects from 3D connectivity, tied to the support they stand on (ray-cast box scenes)."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from segmentation.core.errors import ValidationError
from segmentation.evaluate import score_frame
from segmentation.frame import Frame
from segmentation.objects3d import ObjectsSettings
from segmentation.rgbd import segment_rgbd
from segmentation.rgbdsettings import RgbdSettings
from tests.conftest import box_iou
from tests.segmentation.boxworld import Box, chair, office_chair, render, table


def _truth_box(truth: np.ndarray, label: int) -> tuple[int, int, int, int]:
    ys, xs = np.nonzero(truth == label)
    return int(xs.min()), int(ys.min()), int(xs.max() - xs.min() + 1), int(ys.max() - ys.min() + 1)


def _room() -> tuple[Frame, np.ndarray, list[str]]:
    """A small table in a room, seen from a mobile robot: the floor all around and under the
    table (the floor is the dominant plane), three objects on the table, a chair and a bin
    on the floor."""
    top = 0.5
    boxes = [*table(0.0, 1.7, width=0.8, depth=0.6, height=top),
             Box(-0.25, -0.10, top, top + 0.15, 1.60, 1.75, (30, 160, 30), "box"),
             Box(0.0, 0.07, top, top + 0.12, 1.55, 1.62, (200, 60, 60), "can"),
             Box(0.15, 0.30, top, top + 0.08, 1.75, 1.85, (30, 200, 220), "book"),
             *chair(-1.0, 2.2), Box(0.7, 0.95, 0.0, 0.3, 1.3, 1.55, (160, 60, 160), "bin")]
    return render(boxes, camera_height=1.1, pitch_deg=30)


def test_a_small_table_in_a_room() -> None:
    """Every object is found as one region, on the table and on the floor; the table's legs
    (the front ones touch its top in the image, the back ones only stand under it) and the
    table itself are not reported."""
    frame, truth, names = _room()
    result = segment_rgbd(frame)
    assert result.plane is not None and result.plane.normal[1] < -0.8  # the floor dominates
    r = result.regions
    score = score_frame(r.labels, len(r), truth, len(names))
    assert len(score.matched_truth) == len(names) == len(r), (names, r.boxes.tolist())
    for i, name in enumerate(names):
        best = max(box_iou(_truth_box(truth, i + 1), b) for b in r.boxes)
        assert best >= 0.7, name


def test_the_chair_is_one_region_over_its_legs() -> None:
    frame, truth, names = render(chair(0.0, 2.4), camera_height=1.1, pitch_deg=20)
    r = segment_rgbd(frame).regions
    assert len(r) == 1
    assert box_iou(_truth_box(truth, names.index("chair") + 1), r.boxes[0]) >= 0.8


def test_an_office_chair_s_base_seen_without_its_column_joins_the_seat() -> None:
    """A robot's low view (0.3 m; rtabmap's camera is at 0.43 m): the seat floats over the
    arms of the star base, its column unseen. Tied (base_reach_m 0.4), the arms are no
    regions of their own and the chair's best box covers it; untied (0), they are fragments
    and the best box is the seat's."""
    frame, truth, names = render(office_chair(0.0, 2.0), camera_height=0.3, pitch_deg=0)
    whole = _truth_box(truth, names.index("chair") + 1)

    def run(reach_m: float) -> tuple[float, int]:
        settings = RgbdSettings(objects=ObjectsSettings(base_reach_m=reach_m))
        boxes = segment_rgbd(frame, settings=settings).regions.boxes
        fragments = sum(int(b[3]) < 0.15 * whole[3] for b in boxes)  # an arm alone: a thin strip
        return max(box_iou(whole, b) for b in boxes), fragments

    (tied, tied_fragments), (untied, untied_fragments) = run(0.4), run(0.0)
    assert tied >= 0.7 and tied_fragments == 0  # measured: 0.74, 0
    assert untied < 0.5 and untied_fragments >= 2  # measured: 0.39, 2


def test_objects_on_a_table_with_the_floor_below() -> None:
    """The table top is the dominant plane; the floor below it is a second support; the
    table's front edge and legs are its structure."""
    top = 0.75
    boxes = [*table(0.0, 1.2, width=2.2, depth=1.2, height=top),
             Box(-0.2, -0.05, top, top + 0.2, 1.0, 1.1, (30, 160, 30), "box"),
             Box(0.1, 0.18, top, top + 0.12, 0.95, 1.03, (200, 60, 60), "can")]
    frame, truth, names = render(boxes, camera_height=1.4, pitch_deg=45)
    result = segment_rgbd(frame)
    assert result.plane is not None and abs(result.plane.offset - (1.4 - top)) < 0.05
    r = result.regions
    score = score_frame(r.labels, len(r), truth, len(names))
    assert len(score.matched_truth) == len(names) == len(r), r.boxes.tolist()


@pytest.mark.parametrize("roll_deg", [0.0, 90.0])
def test_a_pose_gives_gravity_whatever_the_roll(roll_deg: float) -> None:
    """Rolled 90 degrees, the floor's normal points along the image's x axis: only the
    frame's pose tells that it is a floor to stand on (and not a wall)."""
    frame, truth, _ = render([Box(-0.15, 0.15, 0.0, 0.3, 1.6, 1.9, (40, 160, 40), "box")],
                             camera_height=1.2, pitch_deg=35)
    t, r = math.radians(35), math.radians(roll_deg)
    x_c, y_c, z_c = (np.array(v, np.float64) for v in
                     ((1, 0, 0), (0, -math.sin(t), -math.cos(t)), (0, math.cos(t), -math.sin(t))))
    if roll_deg:  # rotate the image 90 degrees clockwise: a camera rolled about its z axis
        x_c, y_c = math.cos(r) * x_c + math.sin(r) * y_c, -math.sin(r) * x_c + math.cos(r) * y_c
        color = np.ascontiguousarray(np.rot90(frame.bgr(), -1))
        depth = np.ascontiguousarray(np.rot90(frame.depth, -1))
        truth = np.ascontiguousarray(np.rot90(truth, -1))
        i = frame.intrinsics
        intr = type(i)(i.fy, i.fx, depth.shape[1] - 1 - i.cy, i.cx, depth.shape[1], depth.shape[0])
        frame = Frame(color, depth, intr)
    pose = np.eye(4)
    pose[:3, :3] = np.stack([x_c, y_c, z_c], axis=1)
    with_pose = Frame(frame.bgr(), frame.depth, frame.intrinsics, pose=pose)
    found = segment_rgbd(with_pose).regions
    assert len(found) == 1
    assert box_iou(_truth_box(truth, 1), found.boxes[0]) >= 0.7
    assert cv2.countNonZero((found.labels > 0).astype(np.uint8)) > 0.5 * (truth > 0).sum()


def test_negative_base_settings_are_refused() -> None:
    with pytest.raises(ValidationError, match=r"objects.base_reach_m: got -0.1; accepted: a length >= 0"):
        ObjectsSettings(base_reach_m=-0.1)
