"""The in-process pipeline: segment, measure, classify with the shipped ONNX model."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from segmentation.frame import Frame
from segmentation.regions import Regions
from segmentation.segment import Segmenter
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


def _frames_of(source: str, n: int) -> list[Frame]:
    base = generate_scene(SceneConfig(n_objects=(3, 3)), seed=5)[0]
    return [Frame(base.color, base.depth, base.intrinsics, base.channel_order, k, k, source)
            for k in range(n)]


def test_frames_prepared_one_at_a_time_carry_the_prior_as_one_segmenter_does() -> None:
    pipeline, alone = Pipeline(PipelineSettings(classify=False)), Segmenter()
    for f in _frames_of("cam", 3):
        p = pipeline.prepare(f)
        np.testing.assert_array_equal(p.regions.labels, alone(f).labels)
        assert pipeline.segmenter.prior("cam") == alone.prior("cam")
    prior = pipeline.segmenter.prior("cam")
    assert prior is not None and prior.plane is not None and prior.plane.reused


def test_frames_of_one_source_prepared_at_once_keep_the_later_started_ones_prior() -> None:
    pipeline = Pipeline(PipelineSettings(classify=False))
    first, second = _frames_of("cam", 2)
    entered, release = threading.Event(), threading.Event()

    class Held(Segmenter):  # the first frame ends only after the second one
        def __call__(self, frame: Frame) -> Regions:
            entered.set()
            assert release.wait(30)
            return super().__call__(frame)

    def first_frame() -> None:
        pipeline._local.segmenter = Held()  # this thread's segmenter
        pipeline.prepare(first)

    t = threading.Thread(target=first_frame)
    t.start()
    assert entered.wait(30)
    pipeline.prepare(second)  # started later, ended first: its prior is the one kept
    kept = pipeline.segmenter.prior("cam")
    release.set()
    t.join()
    assert pipeline.segmenter.prior("cam") == kept  # not replaced by the earlier-started frame
    ref = Segmenter()
    ref(second)
    assert kept == ref.prior("cam")  # the second started without the first's prior: afresh
