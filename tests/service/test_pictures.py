"""Pictures of detections: id, class and score, distance, and the state's dot."""

from __future__ import annotations

import numpy as np

from segmentation.synthetic import SceneConfig, generate_scene
from service.detections import MotionState
from service.pictures import STATE_COLORS, detection_picture, detection_texts
from service.pipeline import Pipeline, PipelineSettings


def detections():  # type: ignore[no-untyped-def]
    frame, _ = generate_scene(SceneConfig(n_objects=(3, 3)), seed=4)
    det = Pipeline(PipelineSettings(track=False))(frame)
    n = len(det)
    states = tuple([MotionState.STATIC.value, MotionState.DYNAMIC.value] * n)[:n]
    ids = np.arange(n, dtype=np.int64)
    ids[-1] = -1
    names = ("mug", *det.class_names[1:])
    scores = det.scores.copy()
    scores[0] = 0.875
    dist = det.distances.copy()
    dist[1] = np.nan
    return frame, det.replace(states=states, track_ids=ids, class_names=names, scores=scores,
                              distances=dist)


def test_texts_give_id_class_score_and_distance() -> None:
    _, det = detections()
    texts = detection_texts(det)
    assert texts[0] == f"#0 mug 0.88 {det.distances[0]:.2f} m"
    assert texts[1].startswith("#1 ") and texts[1].endswith(" -")  # no distance
    assert texts[-1].startswith("#- ")  # untracked
    for t, name in zip(texts, det.class_names, strict=True):
        assert (name in t) and (("0." in t) or name == "unknown" or t.endswith("-"))


def test_the_picture_has_each_state_dot_and_the_legend() -> None:
    frame, det = detections()
    img = detection_picture(frame.bgr(), det)
    for state in (MotionState.STATIC.value, MotionState.DYNAMIC.value):
        color = np.array(STATE_COLORS[state], np.uint8)
        assert (img == color).all(axis=2).sum() >= 8, state
    legend = img[-20:, :200]
    assert (legend == 255).all(axis=2).mean() > 0.5  # the white legend strip
    bare = detection_picture(frame.bgr(), det, legend=False)
    assert not (bare[-20:, :200] == 255).all(axis=2).mean() > 0.5
