"""``larger_board``: a board one corner short is found as a part of the real 9x6 board."""

from __future__ import annotations

import pytest

from segmentation.calibration import Board, collect_images
from segmentation.calibration.corners import larger_board
from tests.segmentation.calibration.conftest import OPENCV_BOARD, OPENCV_DIR

LEFT = collect_images([str(OPENCV_DIR / "left*.jpg")])


@pytest.mark.parametrize(("given", "found"), [((8, 6), "9x6"), ((9, 5), "9x6"), ((7, 6), "9x6")])
def test_a_part_of_the_board_is_told_the_larger_board(given: tuple[int, int], found: str) -> None:
    hit = larger_board(LEFT, Board(cols=given[0], rows=given[1], square_m=0.025))
    assert hit is not None and hit[0].label == found and hit[1] in map(str, LEFT)


@pytest.mark.parametrize("board", [OPENCV_BOARD, Board(cols=6, rows=9, square_m=0.025)])
def test_the_whole_board_has_nothing_larger(board: Board) -> None:
    assert larger_board(LEFT, board) is None
