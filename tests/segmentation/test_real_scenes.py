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
#: The issue's bar (issue 14), not yet reached: recall of 90 % over all labelled objects and of
#: 80 % on every frame with 3 or more.  The tests below hold the figures reached so far
#: (docs/segmentation.md), so that a change that loses objects fails; raise them as it gains.
GOAL_TOTAL_RECALL, GOAL_FRAME_RECALL = 0.90, 0.80
FLOOR_FOUND = {"uois_1": 10, "uois_2": 6, "desk_1": 13, "desk_2": 12, "tum_office": 14,
               "nyu": 5, "rtabmap_17": 4, "rtabmap_154": 5, "realsense": 3, "motorcycle": 1}
FLOOR_TOTAL = 73
#: regions that match no labelled object, at most (today's counts; lower them as they fall;
#: desk_2 and tum_office rose by one each, motorcycle fell by one, with the resting rule
#: (segmentation/resting.py), which found the office's globe and two bottles on its cabinet
#: and desk_2's white box: 69 -> 73 found, 75 -> 76 matching nothing)
CEILING_UNMATCHED = {"uois_1": 1, "uois_2": 2, "desk_1": 13, "desk_2": 12, "tum_office": 7,
                     "nyu": 13, "rtabmap_17": 8, "rtabmap_154": 5, "realsense": 8,
                     "motorcycle": 7}
DESK_FOUND = 9  # of the 10 desk objects (five on each TUM desk frame)
DESK_DEPTH_M = 0.05  # depth of a found desk object within this of its labelled box's median
TALL_DISTANCE = 0.05  # the motorcycle's distance within this fraction of the truth
MATCHED_DEPTH_M = 0.3  # every found object's depth within this of its labelled depth
#: found objects whose depth is farther off: (frame, object), with why
DEPTH_EXCEPTIONS = {("tum_office", "yellow_chair"): "the region holds the star base behind the seat"}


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
    assert total >= 150  # ten frames, every object a person would call one
    assert found >= FLOOR_TOTAL, f"{found}/{total} (goal {GOAL_TOTAL_RECALL:.0%})"


@pytest.mark.parametrize("name", list(SCENES))
def test_frame_recall(results: dict[str, FrameResult], name: str) -> None:
    r = results[name]
    missed = [r.labels[i].name for i in r.required if i not in r.match]
    assert len(r.found) >= FLOOR_FOUND[name], f"{len(r.found)}/{len(r.required)}, missed {missed}"


@pytest.mark.parametrize("name", list(SCENES))
def test_regions_that_match_nothing(results: dict[str, FrameResult], name: str) -> None:
    """Regions on no labelled object (a table leg, a wall fragment) do not grow in number."""
    r = results[name]
    unmatched = [r.boxes[j].tolist() for j in r.false_positives]
    assert len(unmatched) <= CEILING_UNMATCHED[name], unmatched


@pytest.mark.parametrize("name", list(SCENES))
def test_found_objects_have_their_depth(results: dict[str, FrameResult], name: str) -> None:
    r = results[name]
    for i in r.found:
        o = r.labels[i]
        truth = truth_depth(r.frame, o)
        if not np.isfinite(truth) or (name, o.name) in DEPTH_EXCEPTIONS:
            continue  # no reading in the labelled box (a laptop screen, far boxes)
        got = r.depth_m[r.match[i]]
        assert abs(got - truth) <= MATCHED_DEPTH_M, (o.name, got, truth)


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


def test_a_motorcycle_standing_on_the_floor_is_one_region(results: dict[str, FrameResult]) -> None:
    """Middlebury's motorcycle (ground-truth depth): one region over the whole object (wheels,
    engine, tank and seat), at the truth's distance within 5 %."""
    r = results["motorcycle"]
    i = next(k for k, o in enumerate(r.labels) if o.name == "motorcycle")
    assert i in r.match, f"no region at IoU >= {IOU}"
    truth = truth_depth(r.frame, r.labels[i])
    assert abs(r.depth_m[r.match[i]] - truth) <= TALL_DISTANCE * truth


def test_chairs_on_the_floor_are_one_region_each(results: dict[str, FrameResult]) -> None:
    """The office chairs of the TUM office and the rtabmap lab (seat, back and base)."""
    found = [(r.name, r.labels[i].name) for r in results.values() for i in r.found
             if r.labels[i].tall and "chair" in r.labels[i].name]
    assert len(found) >= 4, found
