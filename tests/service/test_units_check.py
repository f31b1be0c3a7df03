"""``check_depth_unit`` on the real TUM desk depth: read as millimetres it is 5x too far, and
the hint says TUM's value/5000 (issue 19)."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from segmentation.frame import depth_to_metres
from service.units_check import PLAUSIBLE_MEDIAN_M, check_depth_unit, depth_unit_warning
from tests.conftest import DESK_DIR

RAW = cv2.imread(str(DESK_DIR / "1_depth.png"), cv2.IMREAD_UNCHANGED)  # uint16, value / 5000 m


def test_tum_depth_read_as_millimetres_is_told_to_read_it_as_tum() -> None:
    hint = check_depth_unit(depth_to_metres(RAW, "mm"), unit="mm")
    assert hint is not None and hint.likely_unit == "tum"
    assert hint.median_m == pytest.approx(7.51, abs=0.01)
    assert hint.likely_median_m == pytest.approx(1.502, abs=0.001)
    assert hint.text() == ("read as mm its median depth is 7.51 m, implausible for an RGB-D camera "
                           f"({PLAUSIBLE_MEDIAN_M[0]:g} to {PLAUSIBLE_MEDIAN_M[1]:g} m); read as "
                           "tum (TUM's value/5000) it would be 1.5 m")


def test_the_right_unit_gives_no_hint() -> None:
    assert check_depth_unit(depth_to_metres(RAW, "tum"), unit="tum") is None


def test_float_metres_holding_millimetres_are_told_so() -> None:
    hint = check_depth_unit(RAW.astype(np.float32) / 5.0, unit="m")  # the desk in mm, as floats
    assert hint is not None and hint.likely_unit == "mm"
    assert hint.likely_median_m == pytest.approx(1.502, abs=0.001)


def test_a_non_linear_unit_or_no_fitting_unit_gets_the_median_only() -> None:
    far = np.full((4, 4), 40.0, np.float32)  # 40 m: no unit makes it an RGB-D scene
    nyu = check_depth_unit(far, unit="nyu")
    assert nyu is not None and nyu.likely_unit == "" and math.isnan(nyu.likely_median_m)
    mm = check_depth_unit(far, unit="mm")  # as TUM 8 m, as metres 40 km
    assert mm is not None and mm.likely_unit == "" and ";" not in mm.text()


def test_no_valid_depth_gives_no_hint() -> None:
    assert check_depth_unit(np.full((4, 4), np.nan, np.float32), unit="mm") is None
    assert check_depth_unit(np.zeros((4, 4), np.float32), unit="mm") is None


def test_the_warning_line_carries_the_fix() -> None:
    line = depth_unit_warning(depth_to_metres(RAW, "mm"), unit="mm", command="segment",
                              where="depth d.png", fix=lambda u: f"try --depth-unit {u}")
    assert line is not None
    assert line.startswith("rgbd-detect segment: warning: depth d.png: read as mm its median")
    assert line.endswith(": try --depth-unit tum")
