from __future__ import annotations

import numpy as np
import pytest

from segmentation.core.errors import ValidationError
from service.detections import Detections

NAN = float("nan")


def three() -> Detections:
    """Three objects with distinct values in every column."""
    return Detections(
        source="cam", sequence=4, stamp_ns=1_700_000_000_000_000_000,
        boxes=np.array([[0, 0, 5, 6], [10, 20, 30, 40], [7, 8, 9, 10]], np.int32),
        class_ids=np.array([1, 0, -1], np.int32), class_names=("banana", "apple", "unknown"),
        scores=np.array([0.9, 0.5, 0.1], np.float32),
        centers=np.array([[0.0, 0.1, 1.0], [NAN, NAN, NAN], [0.2, 0.0, 2.0]]),
        sizes=np.array([[0.1, 0.1, 0.1], [NAN, NAN, NAN], [0.2, 0.2, 0.2]]),
        distances=np.array([1.005, NAN, 2.01]), depths=np.array([1.0, NAN, 2.0]),
        valid_depth=np.array([0.9, 0.0, 0.7], np.float32), track_ids=np.array([3, 4, 5], np.int64),
        states=("static", "unknown", "dynamic"), speeds=np.array([0.0, NAN, 0.3]),
        displacements=np.array([0.01, NAN, 0.2]), frame_id="head", timings_ms={"total": 3.0})


def test_detections_are_built_by_keyword() -> None:
    d = three()
    with pytest.raises(TypeError):
        Detections(d.source, d.sequence, d.stamp_ns)  # type: ignore[misc]


def test_select_by_mask_keeps_frame_fields() -> None:
    d = three()
    s = d.select(np.array([True, False, True]))
    assert len(s) == 2
    assert s.track_ids.tolist() == [3, 5] and s.class_names == ("banana", "unknown")
    assert s.states == ("static", "dynamic") and s.boxes.tolist() == [[0, 0, 5, 6], [7, 8, 9, 10]]
    np.testing.assert_array_equal(s.centers, d.centers[[0, 2]])
    for name in ("scores", "sizes", "distances", "depths", "valid_depth", "speeds", "displacements",
                 "class_ids"):
        np.testing.assert_array_equal(getattr(s, name), getattr(d, name)[[0, 2]])
        assert getattr(s, name).dtype == getattr(d, name).dtype
    assert (s.source, s.sequence, s.stamp_ns, s.frame_id) == (d.source, d.sequence, d.stamp_ns, d.frame_id)
    assert s.timings_ms == d.timings_ms
    assert not s.boxes.flags.writeable


def test_select_by_indices_in_the_order_given() -> None:
    d = three()
    s = d.select([2, 0])
    assert s.track_ids.tolist() == [5, 3] and s.class_names == ("unknown", "banana")
    assert d.select(np.array([-1], np.int64)).track_ids.tolist() == [5]
    assert d.select((1,)).states == ("unknown",)


def test_select_nothing() -> None:
    d = three()
    for none in ([], np.array([], np.int64), np.zeros(3, bool)):
        s = d.select(none)
        assert len(s) == 0 and s.boxes.shape == (0, 4) and s.centers.shape == (0, 3)
        assert s.class_names == () and s.states == () and s.source == "cam"
    empty = Detections.empty(source="cam", sequence=0, stamp_ns=0)
    assert len(empty.select([])) == 0 and len(empty.select(np.zeros(0, bool))) == 0


@pytest.mark.parametrize(("bad", "got"), [
    (np.array([True, False]), r"shape \(2,\) and dtype bool"),
    (np.zeros(0, bool), r"shape \(0,\) and dtype bool"),
    (np.array([[0, 1]]), r"shape \(1, 2\)"),
    ([0, 3], "index 3"),
    ([-4], "index -4"),
    ([0.0, 1.0], r"\[0\.0, 1\.0\]"),
    (np.array([0.5]), "dtype float64"),
    (["a"], r"\['a'\]"),
    (2, "2"),
    ([[0], [1, 2]], r"\[\[0\], \[1, 2\]\]"),
])
def test_select_rejects_bad_input(bad: object, got: str) -> None:
    accepted = r"accepted: a boolean mask of shape \(3,\) or a 1-D array or sequence of integers in \[-3, 3\)"
    with pytest.raises(ValidationError, match=rf"^mask_or_indices: got .*{got}.*; {accepted}$"):
        three().select(bad)  # type: ignore[arg-type]
