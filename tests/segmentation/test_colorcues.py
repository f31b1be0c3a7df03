from __future__ import annotations

import cv2
import numpy as np

from segmentation.colorcues import block_colors, color_outliers


def test_block_colors_are_the_area_downscale() -> None:
    bgr = np.random.default_rng(0).integers(0, 256, (48, 64, 3), np.uint8)
    small = cv2.resize(bgr, (32, 24), interpolation=cv2.INTER_AREA)
    flat = np.array([0, 5, 32 * 23 + 31, 400], np.intp)
    got = block_colors(bgr, flat, 32, 2).reshape(-1, 3)
    np.testing.assert_array_equal(got, small.reshape(-1, 3)[flat])


def test_color_outliers_flags_only_off_support_colors() -> None:
    bgr = np.full((40, 40, 3), (200, 190, 180), np.uint8)  # a beige table ...
    bgr += np.random.default_rng(1).integers(0, 4, bgr.shape, dtype=np.uint8)  # ... with noise
    bgr[10:20, 10:20] = (20, 20, 20)  # a black object (at 20x20 grid pixels 5..9)
    support = np.ones((20, 20), bool)
    support[5:10, 5:10] = False
    candidates = np.zeros((20, 20), bool)
    candidates[4:11, 4:11] = True  # the object and a ring of table around it
    out = color_outliers(bgr, 2, support, candidates, color_distance=4.0)
    expected = np.zeros((20, 20), bool)
    expected[5:10, 5:10] = True
    np.testing.assert_array_equal(out, expected)
