"""Pieces to objects on small hand-made grids (one row of pieces standing on a table)."""

from __future__ import annotations

import numpy as np

from segmentation.pieces import merge_by_color, merge_pieces

FOOT = 0.05


def _scene(colors: tuple[tuple[int, int, int], ...], bottoms: tuple[float, ...],
           *, groups: tuple[int, ...] | None = None, parts: tuple[int, ...] | None = None,
           step_between: bool = False) -> tuple[np.ndarray, ...]:
    """Pieces 1..k side by side (10 x 10 px each, a 1-px watershed line between them), each
    with its color, the height of its lowest pixel, its group and its 3D component."""
    k = len(colors)
    h, w = 10, 11 * k
    labels = np.zeros((h, w), np.int32)
    bgr = np.zeros((h, w, 3), np.uint8)
    height = np.full((h, w), np.nan, np.float32)
    grp = np.zeros((h, w), np.int32)
    prt = np.zeros((h, w), np.int32)
    evidence = np.zeros((h, w), bool)
    for i in range(k):
        x0 = i * 11
        labels[:, x0:x0 + 10] = i + 1
        bgr[:, x0:x0 + 10] = colors[i]
        # heights grow upwards from the piece's bottom (row 9) by 1 cm a row
        height[:, x0:x0 + 10] = (bottoms[i] + 0.01 * (9 - np.arange(h)))[:, None]
        grp[:, x0:x0 + 10] = 1 if groups is None else groups[i]
        prt[:, x0:x0 + 10] = 1 if parts is None else parts[i]
        if step_between and i:
            evidence[:, x0 - 2:x0 + 1] = True
    return labels, grp, prt, height, evidence, bgr


def _merge(scene: tuple[np.ndarray, ...]) -> list[int]:
    labels, grp, prt, height, evidence, bgr = scene
    n = int(labels.max())
    lut = merge_pieces(labels, n, grp, prt, height, evidence, bgr, foot_height_m=FOOT,
                       min_evidence=0.5, min_color_lab=25.0)
    return lut[1:].tolist()


RED, BLUE, GREY = (40, 40, 200), (200, 60, 40), (120, 120, 120)


def test_a_piece_without_a_foot_joins_its_neighbour() -> None:
    """A mug's rim: same color, high above the component's bottom."""
    assert _merge(_scene((GREY, GREY), (0.0, 0.08))) == [1, 1]


def test_two_standing_pieces_of_different_colors_are_two_objects() -> None:
    assert _merge(_scene((RED, BLUE), (0.0, 0.01))) == [1, 2]


def test_two_standing_pieces_of_one_color_need_a_depth_step() -> None:
    assert _merge(_scene((GREY, GREY), (0.0, 0.01))) == [1, 1]
    assert _merge(_scene((GREY, GREY), (0.0, 0.01), step_between=True)) == [1, 2]


def test_a_piece_high_up_joins_even_if_its_color_differs() -> None:
    """A drill's orange top over its black handle: no foot of its own, so one object."""
    assert _merge(_scene((RED, BLUE), (0.0, 0.12))) == [1, 1]


def test_pieces_of_other_components_of_the_group_join_it() -> None:
    """A chair's legs (another 3D component of the chair's group) join the seat, though they
    stand and differ in color."""
    assert _merge(_scene((RED, BLUE), (0.0, 0.0), parts=(1, 2))) == [1, 1]


def test_pieces_of_different_groups_never_merge() -> None:
    assert _merge(_scene((GREY, GREY), (0.0, 0.08), groups=(1, 2), parts=(1, 2))) == [1, 2]


def test_merge_by_color_joins_like_colored_neighbours() -> None:
    labels, _, _, _, _, bgr = _scene((GREY, GREY, RED), (0.0, 0.0, 0.0))
    assert merge_by_color(labels, 3, bgr, max_color_lab=25.0)[1:].tolist() == [1, 1, 2]
