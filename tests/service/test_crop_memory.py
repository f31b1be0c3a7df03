"""Class reuse for unchanged crops: the memory's rules, and the pipeline with the shipped model."""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
import pytest

from models.classifier import Classification
from segmentation.core.errors import ValidationError
from segmentation.synthetic import SceneConfig, generate_scene
from service.crop_memory import CropMemory, CropMemorySettings, box_iou_matrix
from service.pipeline import Pipeline, PipelineSettings

S = 8  # crop side of the unit tests


def crops_of(*levels: int) -> np.ndarray:
    """Crops of constant grey ``levels`` with a little texture (n, S, S, 3)."""
    ramp = np.arange(S * S * 3, dtype=np.int64).reshape(S, S, 3) % 5
    return np.stack([np.clip(v + ramp, 0, 255) for v in levels]).astype(np.uint8)


BOXES = np.array([[10, 10, 40, 40], [100, 20, 30, 60]], np.int32)


def remembered(settings: CropMemorySettings | None = None) -> CropMemory:
    """A memory that saw BOXES with two crops classified as 'apple' and 'mug'."""
    mem = CropMemory(settings)
    crops = crops_of(50, 200)
    first = mem.recall("cam", BOXES, crops)
    assert (first.source == -1).all()  # nothing remembered yet
    mem.remember("cam", BOXES, first, np.array([0, 1], np.int32), ("apple", "mug"),
                 np.array([0.9, 0.8], np.float32))
    return mem


def test_unchanged_crops_take_the_remembered_class() -> None:
    mem = remembered()
    again = mem.recall("cam", BOXES[::-1].copy(), crops_of(201, 51))  # order swapped, 1 level off
    assert again.source.tolist() == [1, 0]
    assert again.names == ("mug", "apple") and again.class_ids.tolist() == [1, 0]
    np.testing.assert_allclose(again.scores, [0.8, 0.9])
    assert again.missing.size == 0 and again.ages.tolist() == [1, 1]


def test_a_changed_crop_a_moved_box_or_another_source_is_classified() -> None:
    mem = remembered()
    changed = mem.recall("cam", BOXES, crops_of(50, 120))  # the second crop's pixels changed
    assert changed.source.tolist() == [0, -1] and changed.missing.tolist() == [1]
    moved = BOXES.copy()
    moved[0, 0] += 8  # IoU 0.67 with its old box
    assert mem.recall("cam", moved, crops_of(50, 200)).source.tolist() == [-1, 1]
    assert (mem.recall("other", BOXES, crops_of(50, 200)).source == -1).all()
    mem.forget("cam")
    assert (mem.recall("cam", BOXES, crops_of(50, 200)).source == -1).all()


def test_two_new_crops_do_not_share_one_answer() -> None:
    mem = remembered()
    twins = np.array([[10, 10, 40, 40], [11, 10, 40, 40]], np.int32)
    got = mem.recall("cam", twins, crops_of(50, 50))
    assert got.source.tolist() == [0, -1]  # the exact box keeps it, the other is classified


def test_an_answer_is_checked_again_after_max_age_frames() -> None:
    mem = remembered(CropMemorySettings(max_age_frames=3))
    crops = crops_of(50, 200)
    ids, names, scores = np.array([0, 1], np.int32), ("apple", "mug"), np.array([0.9, 0.8], np.float32)
    sources = []
    for _ in range(4):
        got = mem.recall("cam", BOXES, crops)
        sources.append(got.source.tolist())
        mem.remember("cam", BOXES, got, ids, names, scores)
    assert sources == [[0, 1], [0, 1], [-1, -1], [0, 1]]


def test_drift_is_measured_against_the_crop_that_was_classified() -> None:
    mem = remembered(CropMemorySettings(max_mean_abs_diff=4.0))
    ids, names, scores = np.array([0, 1], np.int32), ("apple", "mug"), np.array([0.9, 0.8], np.float32)
    for level in (53, 56):  # 3 levels a frame: each step is small, the sum is not
        got = mem.recall("cam", BOXES, crops_of(level, 200))
        mem.remember("cam", BOXES, got, ids, names, scores)
    assert got.source.tolist() == [-1, 1]


def test_disabled_remembers_nothing() -> None:
    mem = remembered(CropMemorySettings(enabled=False))
    assert (mem.recall("cam", BOXES, crops_of(50, 200)).source == -1).all()


@pytest.mark.parametrize(("field", "value", "match"), [
    ("min_box_iou", 0.0, "min_box_iou.*0 < iou <= 1"),
    ("max_mean_abs_diff", 300.0, "max_mean_abs_diff.*0 to 255"),
    ("max_age_frames", 0, "max_age_frames.*>= 1")])
def test_settings_are_validated(field: str, value: float, match: str) -> None:
    with pytest.raises(ValidationError, match=match):
        CropMemorySettings(**{field: value})  # type: ignore[arg-type]


def test_box_iou_matrix() -> None:
    iou = box_iou_matrix(BOXES, np.array([[10, 10, 40, 40], [30, 10, 40, 40], [0, 0, 0, 0]], np.int32))
    np.testing.assert_allclose(iou[0], [1.0, 20 / 60, 0.0])
    assert iou.shape == (2, 3) and iou[1].max() == 0.0


def test_the_pipeline_classifies_a_still_scene_once() -> None:
    """Real model: the second frame of a still camera makes no network call for its crops,
    and answers exactly what the first did; a moved scene is classified again."""
    frame, _ = generate_scene(SceneConfig(n_objects=(4, 4)), seed=11)
    pipe = Pipeline(PipelineSettings(track=False))
    assert pipe.classifier is not None
    calls: list[int] = []
    real = pipe.classifier.classify

    def counting(crops: Any) -> Classification:
        calls.append(len(crops))
        return real(crops)

    pipe.classifier.classify = counting  # type: ignore[method-assign]  # counts the calls
    first = pipe(frame)
    second = pipe(dataclasses.replace(frame, sequence=frame.sequence + 1))
    assert len(first) >= 3 and calls == [len(first)]
    assert second.class_names == first.class_names
    np.testing.assert_array_equal(second.scores, first.scores)
    other, _ = generate_scene(SceneConfig(n_objects=(4, 4)), seed=12)
    third = pipe(dataclasses.replace(other, source=frame.source))
    assert len(calls) == 2 and calls[1] >= 1 and len(third) >= 1
    off = Pipeline(PipelineSettings(track=False, reuse=CropMemorySettings(enabled=False)),
                   classifier=pipe.classifier)
    off(frame)
    off(frame)
    assert len(calls) == 4
