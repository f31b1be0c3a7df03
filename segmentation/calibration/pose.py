"""Camera pose from one view of a board lying on the table (``cv2.solvePnP``).

The world frame is the board's, turned so that z points up out of the table (towards the side
the camera sees the board from) and the board lies at x, y >= 0: origin at the first corner
(canonical order, see :mod:`~segmentation.calibration.corners`) or at the board centre, one axis
along the board's first row and the other along its first column, right-handed.  When the
board's own z (x along the rows, y down the columns) points away from the camera, as it does for
a board seen from the front, the axes are swapped and z reversed (a 180-degree turn about the
x = y diagonal); otherwise they are the board's own.  The result is the camera-to-world 4x4
(``p_world = M @ p_camera``, metres), the fixed extrinsic the tracker's world mode uses.
Translations are only as right as the square size.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from segmentation.calibration.camera_io import Extrinsic
from segmentation.calibration.corners import DEFAULT_SUBPIX_WINDOW, Board, Detector, find_corners, load_gray
from segmentation.calibration.errors import CalibrationError
from segmentation.frame import Intrinsics

__all__ = ["BoardPose", "Origin", "board_pose", "pose_from_image"]

# 180 degrees about the x = y diagonal: z turns towards the camera and the board stays at x, y >= 0
FLIP_TO_Z_UP = np.array([[0.0, 1.0, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0], [0.0, 0.0, -1.0, 0.0],
                         [0.0, 0.0, 0.0, 1.0]])


class Origin(StrEnum):
    """Where the world origin sits on the board."""

    CORNER = "corner"  # the first inner corner
    CENTER = "center"  # the centre of the inner-corner grid


@dataclass(frozen=True, slots=True, kw_only=True)
class BoardPose:
    """The camera's pose in the board (world) frame."""

    camera_to_world: NDArray[np.float64]
    """(4, 4) p_world = camera_to_world @ p_camera, metres."""
    rms_px: float
    """Reprojection RMS of the board corners at this pose."""
    board: Board
    origin: Origin
    image: str = ""

    @property
    def world_to_camera(self) -> NDArray[np.float64]:
        return np.asarray(np.linalg.inv(self.camera_to_world), dtype=np.float64)

    @property
    def camera_position_m(self) -> NDArray[np.float64]:
        """(3,) the camera centre in the world frame; its z is the height above the board."""
        return self.camera_to_world[:3, 3]

    def extrinsic(self) -> Extrinsic:
        """As a ``camera_to_world`` :class:`Extrinsic` with its facts as metadata."""
        return Extrinsic(source="camera", target="world", matrix=self.camera_to_world, metadata={
            "world": f"board frame: origin at the board {self.origin.value}, z up out of the board "
                     "(towards the camera), x and y along its first column and row (board at x, y >= 0)",
            "rms_px": self.rms_px, "board": self.board.label, "square_m": self.board.square_m,
            "image": self.image})


def board_pose(corners: NDArray[np.floating[Any]], intrinsics: Intrinsics, board: Board, *,
               origin: Origin = Origin.CORNER, image: str = "") -> BoardPose:
    """The camera pose from the board's (cols*rows, 2) corners in one image."""
    pts = np.asarray(corners, dtype=np.float64).reshape(-1, 2)
    if pts.shape[0] != board.corner_count or not np.isfinite(pts).all():
        raise CalibrationError("board corners", f"{pts.shape[0]} points",
                               f"{board.corner_count} finite points ({board.label} board)")
    obj = board.object_points().astype(np.float64)
    if Origin(origin) is Origin.CENTER:
        obj[:, :2] -= np.array([(board.cols - 1) / 2, (board.rows - 1) / 2]) * board.square_m
    k = intrinsics.matrix
    d = np.asarray(intrinsics.distortion, dtype=np.float64)
    ok, rvec, tvec = cv2.solvePnP(obj, pts, k, d, flags=cv2.SOLVEPNP_IPPE)
    if not ok:
        raise CalibrationError("solvePnP", "no pose for these corners", "a flat, fully visible board")
    rvec, tvec = cv2.solvePnPRefineLM(obj, pts, k, d, rvec, tvec)
    proj = cv2.projectPoints(obj, rvec, tvec, k, d)[0].reshape(-1, 2)
    rms = float(np.sqrt(np.mean(np.sum((proj - pts) ** 2, axis=1))))
    board_to_camera = np.eye(4)
    board_to_camera[:3, :3] = cv2.Rodrigues(rvec)[0]
    board_to_camera[:3, 3] = np.asarray(tvec).ravel()
    camera_to_board = np.asarray(np.linalg.inv(board_to_camera), dtype=np.float64)
    if camera_to_board[2, 3] < 0:  # the camera sits on the board's -z side: turn z up towards it
        camera_to_board = FLIP_TO_Z_UP @ camera_to_board
    camera_to_board[3] = (0.0, 0.0, 0.0, 1.0)
    camera_to_board.flags.writeable = False
    return BoardPose(camera_to_world=camera_to_board, rms_px=rms, board=board, origin=Origin(origin),
                     image=image)


def pose_from_image(path: str | Path, intrinsics: Intrinsics, board: Board, *,
                    detector: Detector = Detector.CLASSIC, subpix_window: int = DEFAULT_SUBPIX_WINDOW,
                    origin: Origin = Origin.CORNER) -> BoardPose:
    """Find the board in one image and return the camera pose in its frame."""
    gray = load_gray(path)
    size = (gray.shape[1], gray.shape[0])
    if size != (intrinsics.width, intrinsics.height):
        raise CalibrationError(f"image {path}", f"size {size[0]}x{size[1]}",
                               f"the intrinsics' image size {intrinsics.width}x{intrinsics.height}")
    hit = find_corners(gray, board, detector=Detector(detector), subpix_window=subpix_window)
    if hit is None:
        raise CalibrationError(f"{board.label} board", f"not found in {path}",
                               f"an image showing the whole board with {board.cols}x{board.rows} "
                               "inner corners")
    return board_pose(hit[0], intrinsics, board, origin=origin, image=str(path))
