"""The in-process pipeline: segment, measure, classify with the shipped ONNX model."""

from __future__ import annotations

import numpy as np
import pytest

from segmentation.synthetic import SceneConfig, generate_scene
from service.detections import Detections, MotionState
from service.pipeline import Pipeline, PipelineSettings


@pytest.fixture(scope="module")
def pipeline() -> Pipeline:
    return Pipeline(PipelineSettings(track=False))


def test_detections_columns_and_distances(pipeline: Pipeline) -> None:
    frame, truth = generate_scene(SceneConfig(n_objects=(4, 6)), seed=3)
    det = pipeline(frame)
    n = len(det)
    assert n >= len(truth.ids) - 1
    assert det.boxes.shape == (n, 4) and det.centers.shape == (n, 3) and det.sizes.shape == (n, 3)
    assert set(det.class_names) <= {*pipeline.model_card["classes"], "unknown"}  # type: ignore[misc]
    assert ((det.scores >= 0) & (det.scores <= 1)).all()
    np.testing.assert_allclose(det.distances, np.linalg.norm(det.centers, axis=1))
    assert ((det.sizes[:, :2] > 0.02) & (det.sizes[:, :2] < 0.5)).all()  # objects 5-20 cm
    assert set(det.states) <= {m.value for m in MotionState}
    assert {"segment", "measure", "classify", "total"} <= set(det.timings_ms)
    assert det.source == frame.source and det.sequence == frame.sequence


def test_unknown_below_the_confidence_threshold() -> None:
    frame, _ = generate_scene(SceneConfig(n_objects=(3, 3)), seed=5)
    sure = Pipeline(PipelineSettings(classifier=PipelineSettings().classifier.__class__(
        min_confidence=1.0), track=False))
    det = sure(frame)
    assert det.class_names == ("unknown",) * len(det)
    assert (det.class_ids == -1).all()


def test_without_classifier_and_with_a_tracker(pipeline: Pipeline) -> None:
    seen: list[int] = []

    def tracker_factory(source: str) -> object:
        def track(d: Detections, *, pose: object = None) -> Detections:
            seen.append(d.sequence)
            return d.replace(track_ids=d.track_ids + 100)
        return track

    p = Pipeline(PipelineSettings(classify=False), tracker_factory=tracker_factory)  # type: ignore[arg-type]
    frame, _ = generate_scene(SceneConfig(n_objects=(2, 2)), seed=6)
    det = p(frame)
    assert det.class_names == ("unknown",) * len(det) and seen == [frame.sequence]
    assert det.track_ids.min() >= 100 and "track" in det.timings_ms
