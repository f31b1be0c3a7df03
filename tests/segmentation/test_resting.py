"""Objects resting on objects (segmentation/resting.py), on ray-cast box scenes."""

from __future__ import annotations

import numpy as np
import pytest

from segmentation.core.errors import ValidationError
from segmentation.evaluate import score_frame
from segmentation.frame import Frame
from segmentation.objects3d import ObjectsSettings
from segmentation.resting import RestingSettings
from segmentation.rgbd import segment_rgbd
from segmentation.rgbdsettings import RgbdSettings
from tests.segmentation.boxworld import Box, render, table

TOP = 0.7  # the table's height (m)
CABINET = 0.4  # the cabinet's height on it


def _cabinet_scene() -> tuple[Frame, np.ndarray, list[str]]:
    """A cabinet on a table (the camera above, as a person looks at a desk), a box and a can
    on the cabinet's top, and a mug on the table beside it."""
    top = TOP + CABINET
    boxes = [*table(0.0, 2.0, width=1.4, depth=0.8, height=TOP),
             Box(-0.45, 0.05, TOP, top, 1.75, 2.2, (200, 200, 200), "cabinet"),
             Box(-0.38, -0.22, top, top + 0.22, 1.85, 2.0, (40, 60, 200), "box"),
             Box(-0.12, -0.04, top, top + 0.18, 1.85, 1.93, (40, 180, 40), "can"),
             Box(0.3, 0.4, TOP, TOP + 0.1, 1.8, 1.9, (160, 40, 160), "mug")]
    return render(boxes, camera_height=1.6, pitch_deg=25)


def _found(resting: RestingSettings) -> tuple[int, int, int]:
    """Labelled objects matched one to one, regions, labelled objects."""
    frame, truth, names = _cabinet_scene()
    settings = RgbdSettings(objects=ObjectsSettings(resting=resting))
    r = segment_rgbd(frame, settings=settings).regions
    score = score_frame(r.labels, len(r), truth, len(names))
    return len(score.matched_truth), len(r), len(names)


def test_what_stands_on_a_cabinet_is_its_own_object() -> None:
    found, regions, n = _found(RestingSettings())
    assert (found, regions) == (n, n)


def test_without_the_rule_the_cabinet_and_its_load_are_one() -> None:
    """The scene needs the rule: the cabinet's top is too small to be a support."""
    found, regions, n = _found(RestingSettings(min_level_m=0))
    assert found < n and regions < n


@pytest.mark.parametrize(("field", "value"), [("min_level_m", -0.1), ("min_face_px", 0),
                                              ("cut_foot_m", float("nan")), ("foot_m", True)])
def test_bad_resting_settings_are_named(field: str, value: object) -> None:
    with pytest.raises(ValidationError, match=f"objects.resting.{field}"):
        RestingSettings(**{field: value})  # type: ignore[arg-type]
