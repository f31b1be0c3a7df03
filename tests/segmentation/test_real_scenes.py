"""The real-scene regression suite: the rgbd preset on hand-labelled real frames.

Boxes were drawn by hand (tests/data/real_scenes/README.md); a labelled object is found when
a region's box matches it at IoU >= 0.5 (one-to-one, optimal assignment).  Run with ``-s``
to see the per-frame table that docs/segmentation.md quotes.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest
from scipy.optimize import linear_sum_assignment

from segmentation.frame import Frame
from segmentation.measure import measure
from segmentation.segment import segment
from tests.conftest import box_iou
from tests.segmentation.desk_labels import DESK_OBJECTS
from tests.segmentation.real_scenes import SCENES, LabeledObject, load_labels, load_scene, truth_depth

IOU = 0.5  # a box matches a label at this IoU
TOTAL_RECALL = 0.90  # of all labelled (non-optional) objects
FRAME_RECALL = 0.80  # on every frame with at least FRAME_MIN_OBJECTS objects
FRAME_MIN_OBJECTS = 3
DESK_FOUND = 9  # of the 10 desk objects (five on each TUM desk frame)
DESK_DEPTH_M = 0.05  # depth of a found desk object within this of its labelled box's median
TALL_DISTANCE = 0.05  # a tall object's distance within this fraction of the truth
MATCHED_DEPTH_M = 0.15  # every found object's depth within this of its labelled depth


@dataclass(frozen=True)
class FrameResult:
    name: str
    frame: Frame
    labels: list[LabeledObject]
    boxes: np.ndarray
    depth_m: np.ndarray
    distance_m: np.ndarray
    match: dict[int, int]  # label index -> region index

    @property
    def required(self) -> list[int]:
        return [i for i, o in enumerate(self.labels) if not o.optional]

    @property
    def found(self) -> list[int]:
        return [i for i in self.required if i in self.match]

    @property
    def false_positives(self) -> list[int]:
        """Regions that match no label (those on an optional object count as neither)."""
        matched = set(self.match.values())
        optional = [o.box for o in self.labels if o.optional]
        return [j for j in range(len(self.boxes)) if j not in matched
                and not any(box_iou(b, self.boxes[j]) >= IOU for b in optional)]


def evaluate(name: str) -> FrameResult:
    frame = load_scene(name)
    labels = load_labels(name)
    regions = segment(frame)
    m = measure(frame, regions)
    iou = np.array([[box_iou(o.box, b) for b in regions.boxes] for o in labels],
                   np.float64).reshape(len(labels), len(regions))
    match: dict[int, int] = {}
    if iou.size:
        rows, cols = linear_sum_assignment(-iou)
        match = {int(i): int(j) for i, j in zip(rows, cols, strict=True) if iou[i, j] >= IOU}
    return FrameResult(name, frame, labels, regions.boxes.copy(), m.depth_m.copy(),
                       m.distance_m.copy(), match)


@pytest.fixture(scope="module")
def results() -> dict[str, FrameResult]:
    out = {name: evaluate(name) for name in SCENES}
    print(f"\n{'frame':<12} {'found':>7} {'recall':>7} {'regions':>8} {'unmatched':>9}  missed")
    for r in out.values():
        missed = ", ".join(r.labels[i].name for i in r.required if i not in r.match)
        print(f"{r.name:<12} {len(r.found):>3}/{len(r.required):<3} "
              f"{len(r.found) / max(1, len(r.required)):>7.0%} {len(r.boxes):>8} "
              f"{len(r.false_positives):>9}  {missed}")
    found = sum(len(r.found) for r in out.values())
    total = sum(len(r.required) for r in out.values())
    print(f"{'all':<12} {found:>3}/{total:<3} {found / total:>7.1%}")
    return out


def test_total_recall(results: dict[str, FrameResult]) -> None:
    found = sum(len(r.found) for r in results.values())
    total = sum(len(r.required) for r in results.values())
    assert total >= 60  # at least ten frames, every object a person would call one
    assert found / total >= TOTAL_RECALL, f"{found}/{total}"


@pytest.mark.parametrize("name", list(SCENES))
def test_frame_recall(results: dict[str, FrameResult], name: str) -> None:
    r = results[name]
    if len(r.required) < FRAME_MIN_OBJECTS:
        pytest.skip(f"{name}: fewer than {FRAME_MIN_OBJECTS} labelled objects")
    missed = [r.labels[i].name for i in r.required if i not in r.match]
    assert len(r.found) >= FRAME_RECALL * len(r.required), f"missed {missed}"


@pytest.mark.parametrize("name", list(SCENES))
def test_found_objects_have_their_depth(results: dict[str, FrameResult], name: str) -> None:
    r = results[name]
    for i, j in r.match.items():
        truth = truth_depth(r.frame, r.labels[i])
        assert abs(r.depth_m[j] - truth) <= MATCHED_DEPTH_M, (r.labels[i].name, r.depth_m[j], truth)


def test_desk_objects(results: dict[str, FrameResult]) -> None:
    """The mouse, mug, two cans and tape roll on both TUM desk frames, within 5 cm."""
    good = []
    for index in (1, 2):
        r = results[f"desk_{index}"]
        for name in DESK_OBJECTS[index]:
            i = next(k for k, o in enumerate(r.labels) if o.name == name)
            if i in r.match and abs(r.depth_m[r.match[i]] - truth_depth(r.frame, r.labels[i])) \
                    <= DESK_DEPTH_M:
                good.append((index, name))
    assert len(good) >= DESK_FOUND, good


def test_tall_objects_are_one_region(results: dict[str, FrameResult]) -> None:
    """A chair or a motorcycle standing on the floor: one region over the whole object."""
    tall = [(r, i) for r in results.values() for i, o in enumerate(r.labels) if o.tall]
    assert tall
    for r, i in tall:
        o = r.labels[i]
        assert i in r.match, f"{r.name} {o.name}: no region at IoU >= {IOU}"
        truth = truth_depth(r.frame, o)
        assert abs(r.depth_m[r.match[i]] - truth) <= TALL_DISTANCE * truth, (r.name, o.name)
