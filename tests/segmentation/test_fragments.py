from __future__ import annotations

import numpy as np
import pytest

from segmentation.evaluate import SegmentationScore, score_frame
from segmentation.fragments import merge_fragments
from segmentation.rgbdsettings import RgbdSettings
from segmentation.segment import SegmentSettings, segment
from segmentation.synthetic import SceneConfig, generate_scene

OPTS = {"max_area_ratio": 0.25, "min_shared": 0.35, "max_lab_distance": 12.0}


def _scene() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A dark 40x40 object (label 1) with a piece cut off at its bottom edge (label 2) by a
    watershed line, a small red object touching it on the right (3) and a small dark one
    touching it only at a corner (4)."""
    bgr = np.full((80, 100, 3), (190, 200, 210), np.uint8)  # a light table
    labels = np.zeros((80, 100), np.int32)
    boundary = np.zeros((80, 100), bool)
    bgr[10:50, 10:50] = (30, 30, 30)
    labels[10:50, 10:50] = 1
    labels[38:50, 20:32] = 2  # the fragment, on the object's bottom edge
    boundary[37, 19:33] = boundary[37:50, 19] = boundary[37:50, 32] = True
    labels[boundary] = 0
    bgr[20:32, 51:63] = (40, 40, 200)  # red, beside the object
    labels[20:32, 51:63] = 3
    boundary[20:32, 50] = True
    bgr[51:60, 51:60] = (30, 30, 30)  # dark like the object, touching it only at a corner
    labels[51:60, 51:60] = 4
    watershed = np.where(boundary, -1, np.where(labels > 0, labels + 1, 1)).astype(np.int32)
    return labels, watershed, bgr


def test_a_piece_of_an_object_is_merged_and_its_watershed_line_closed() -> None:
    labels, watershed, bgr = _scene()
    before = labels.copy()
    out = merge_fragments(labels, watershed, bgr, **OPTS)
    np.testing.assert_array_equal(labels, before)  # the input is left alone
    assert int(out.max()) == 3  # 1 + 2 merged, 3 and 4 kept, relabelled 1..3
    assert len(np.unique(out[10:50, 10:50])) == 1 and out[40, 25] == out[15, 15] != 0
    assert out[37, 25] == out[15, 15]  # the line between them is closed
    assert out[25, 55] not in (0, out[15, 15])  # the red object is another object
    assert out[55, 55] not in (0, out[15, 15])  # so is the dark one beside it


@pytest.mark.parametrize("opts", [{"max_area_ratio": 0.0}, {"max_lab_distance": 1.0},
                                  {"min_shared": 0.9}])
def test_each_condition_can_keep_the_piece(opts: dict[str, float]) -> None:
    labels, watershed, bgr = _scene()
    bgr[38:50, 20:32] = (60, 30, 30) if "max_lab_distance" in opts else (30, 30, 30)
    out = merge_fragments(labels, watershed, bgr, **(OPTS | opts))
    assert int(out.max()) == 4


def test_merging_halves_false_positives_on_generated_scenes() -> None:
    """The option's effect on 20 generated scenes: fewer regions that match nothing, every
    object still found.  (Since pieces of one 3D component are merged by default, few
    fragments are left for it: 2 of 91 regions on these scenes, 1 with the option.)"""
    off, on = SegmentationScore(), SegmentationScore()
    merging = SegmentSettings(rgbd=RgbdSettings(merge_max_area_ratio=0.25))
    for seed in range(80, 100):  # beyond the 50 scenes the quality test uses
        frame, truth = generate_scene(SceneConfig(n_objects=(1, 8)), seed=seed)
        for score, settings in ((off, None), (on, merging)):
            r = segment(frame, settings=settings)
            score.add(score_frame(r.labels, len(r), truth.labels, len(truth.ids)))
    assert on.recall >= off.recall
    assert on.n_pred - on.n_matched < off.n_pred - off.n_matched, (on.summary(), off.summary())
