"""Segmentation and measurement quality on 50 generated tabletop scenes (issue 2's bar)."""

from __future__ import annotations

import numpy as np
import pytest

from segmentation.evaluate import SegmentationScore, mask_iou_matrix, score_frame
from segmentation.measure import measure
from segmentation.segment import segment
from segmentation.synthetic import SceneConfig, generate_scene

N_SCENES = 50


@pytest.fixture(scope="module")
def scores() -> dict[str, SegmentationScore]:
    cfg = SceneConfig(n_objects=(1, 8))
    out = {"rgbd": SegmentationScore(), "seed": SegmentationScore()}
    for seed in range(N_SCENES):
        frame, truth = generate_scene(cfg, seed=seed)
        for preset, score in out.items():
            regions = segment(frame, preset=preset)
            m = measure(frame, regions)
            score.add(score_frame(regions.labels, len(regions), truth.labels, len(truth.ids),
                                  pred_distance=m.distance_m, truth_distance=truth.surface_distance))
    return out


def test_rgbd_recall_and_false_positives(scores: dict[str, SegmentationScore]) -> None:
    s = scores["rgbd"]
    assert s.n_truth >= 150  # 1-8 objects a scene
    assert s.recall >= 0.95, s.summary()
    assert s.false_positive_rate <= 0.05, s.summary()


def test_rgbd_distance_error(scores: dict[str, SegmentationScore]) -> None:
    e = scores["rgbd"].distance_errors()
    assert len(e) >= 0.95 * scores["rgbd"].n_truth
    assert float(np.median(e)) <= 0.01
    assert float(np.percentile(e, 95)) <= 0.03


def test_seed_preset_is_the_baseline_we_beat(scores: dict[str, SegmentationScore]) -> None:
    assert scores["seed"].recall < scores["rgbd"].recall - 0.3, scores["seed"].summary()


def test_iou_matrix_and_matching() -> None:
    truth = np.zeros((10, 10), np.int32)
    truth[0:4, 0:4] = 1
    truth[6:10, 6:10] = 2
    pred = np.zeros((10, 10), np.int32)
    pred[0:4, 0:2] = 1  # half of truth 1
    pred[6:10, 6:10] = 2  # exactly truth 2
    pred[5, 0:3] = 3  # nothing
    iou = mask_iou_matrix(pred, truth, 3, 2)
    np.testing.assert_allclose(iou, [[0.5, 0.0], [0.0, 1.0], [0.0, 0.0]])
    fs = score_frame(pred, 3, truth, 2, iou_threshold=0.5)
    assert sorted(zip(fs.matched_pred.tolist(), fs.matched_truth.tolist(), strict=True)) == [(0, 0), (1, 1)]
    strict = score_frame(pred, 3, truth, 2, iou_threshold=0.6)
    assert strict.matched_truth.tolist() == [1]
    total = SegmentationScore()
    total.add(strict)
    assert total.recall == 0.5 and total.false_positive_rate == pytest.approx(2 / 3)
