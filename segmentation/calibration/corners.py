"""Chessboard boards, calibration image discovery and loading, and corner detection.

A board is named by its *inner* corner counts, ``COLSxROWS`` as OpenCV's ``patternSize``
(``9x6``: 9 corners along each row, 6 rows), and its square size in metres.  Corners are found
with ``cv2.findChessboardCorners`` and refined with ``cv2.cornerSubPix`` (the classic detector,
as OpenCV's calibration samples and iai_kinect2 do), or with ``cv2.findChessboardCornersSB``.

The refinement half-window is ``subpix_window`` (11, OpenCV's sample value) but never more than
half the smallest distance between neighbouring corners (ROS camera_calibration's rule): a
window reaching the next corner pulls the refined corner off by pixels, which is what happens
to iai_kinect2's own far views (corners 10 px apart refined with 11).

Corners are returned in a canonical order: the last corner lies right of and/or below the first
(``(last - first) . (1, 1) >= 0``), so two views of the board share one numbering.
"""

from __future__ import annotations

import glob
import math
import re
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from enum import StrEnum
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray
from tqdm import tqdm

from segmentation.calibration.errors import CalibrationError
from segmentation.core.errors import ValidationError

__all__ = [
    "DEFAULT_SUBPIX_WINDOW",
    "IMAGE_SUFFIXES",
    "Board",
    "BoardViews",
    "Detector",
    "collect_images",
    "detect_board",
    "find_corners",
    "larger_board",
    "load_gray",
]

DEFAULT_SUBPIX_WINDOW = 11  # cornerSubPix half-window of OpenCV's calibration samples (a 23x23 window)
MIN_SUBPIX_WINDOW = 2  # the smallest half-window the spacing cap may choose
SUBPIX_ITERATIONS = 30  # cornerSubPix stops after this many iterations ...
SUBPIX_EPS_PX = 0.01  # ... or when a corner moves less than this (OpenCV's stereo_calib values)
MIN_BOARD_SIDE = 3  # findChessboardCorners needs at least 3 inner corners per side
IMAGE_SUFFIXES = frozenset({".png", ".jpg", ".jpeg", ".bmp", ".pgm", ".ppm", ".pnm", ".tif", ".tiff"})
STRETCH_PERCENTILES = (0.5, 99.5)  # 16-bit (IR) images are stretched to 8 bits between these
UINT8_MAX = 255
_BOARD_RE = re.compile(r"^\s*(\d+)\s*[xX]\s*(\d+)\s*$")
BOARD_CHECK_VIEWS = 3
"""Views in which ``larger_board`` looks for a board one inner corner wider or taller (a
``--board`` one corner short finds part of the real board); more views catch a board seen
whole in few images, each look that misses costs ~50 ms (classic detector, 640x480)."""
IMAGE_ACCEPTED = "an 8- or 16-bit grayscale or color image file (PNG, JPEG, BMP, PGM/PPM, TIFF)"


class Detector(StrEnum):
    """How board corners are found."""

    CLASSIC = "classic"  # findChessboardCorners + cornerSubPix: OpenCV's samples, ROS, iai_kinect2
    SB = "sb"  # findChessboardCornersSB (sector-based, sub-pixel on its own; slower)


@dataclass(frozen=True, slots=True, kw_only=True)
class Board:
    """A chessboard: ``cols`` x ``rows`` inner corners, squares of ``square_m`` metres."""

    cols: int
    """Inner corners along each row (OpenCV patternSize width)."""
    rows: int
    """Rows of inner corners (patternSize height)."""
    square_m: float
    """Side of one square in metres (sets the scale of translations, not the intrinsics)."""

    def __post_init__(self) -> None:
        for name in ("cols", "rows"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < MIN_BOARD_SIDE:
                raise ValidationError(f"board.{name}", v, f"an integer >= {MIN_BOARD_SIDE} (inner corners)")
        if not (math.isfinite(self.square_m) and self.square_m > 0):
            raise ValidationError("board.square_m", self.square_m, "a finite square size > 0 in metres")

    @classmethod
    def parse(cls, text: str, *, square_m: float) -> Board:
        """A board from ``"COLSxROWS"`` (inner corners, e.g. ``"9x6"``)."""
        m = _BOARD_RE.match(text)
        if m is None:
            raise ValidationError("board", repr(text), "COLSxROWS inner corners, e.g. 9x6")
        return cls(cols=int(m.group(1)), rows=int(m.group(2)), square_m=square_m)

    @property
    def label(self) -> str:
        return f"{self.cols}x{self.rows}"

    @property
    def pattern_size(self) -> tuple[int, int]:
        """OpenCV's ``patternSize`` (corners per row, rows)."""
        return (self.cols, self.rows)

    @property
    def corner_count(self) -> int:
        return self.cols * self.rows

    def object_points(self) -> NDArray[np.float32]:
        """(cols*rows, 3) corner positions on the board plane (z = 0), row by row, in metres."""
        grid = np.mgrid[0:self.cols, 0:self.rows].T.reshape(-1, 2)
        pts = np.zeros((self.corner_count, 3), dtype=np.float32)
        pts[:, :2] = grid * self.square_m
        return pts


@dataclass(frozen=True, slots=True, kw_only=True)
class BoardViews:
    """The board corners found in a sequence of images of one camera (view index first)."""

    board: Board
    image_size: tuple[int, int]
    """(width, height) of every image."""
    names: tuple[str, ...]
    """The image of each view (n,)."""
    indices: NDArray[np.int64]
    """(n,) position of each view's image in the input list (pairs stereo views)."""
    corners: NDArray[np.float32]
    """(n, cols*rows, 2) pixel corners in board order."""
    windows: NDArray[np.int64]
    """(n,) cornerSubPix half-window used per view (0 = none: SB detector or given corners)."""
    missing: tuple[str, ...] = field(default=())
    """Images in which the board was not found."""

    def __post_init__(self) -> None:
        n = len(self.names)
        k = self.board.corner_count
        if self.corners.shape != (n, k, 2) or self.indices.shape != (n,) or self.windows.shape != (n,):
            raise ValidationError("board views", f"corners {self.corners.shape}, indices "
                                  f"{self.indices.shape}, windows {self.windows.shape} for {n} names",
                                  f"corners (n, {k}, 2), indices (n,), windows (n,)")
        for arr in (self.indices, self.corners, self.windows):
            arr.flags.writeable = False

    def __len__(self) -> int:
        return len(self.names)

    def select(self, keep: Sequence[int]) -> BoardViews:
        """The views at positions ``keep`` (positions in this object, not input indices)."""
        idx = np.asarray(keep, dtype=np.int64)
        return BoardViews(board=self.board, image_size=self.image_size,
                          names=tuple(self.names[i] for i in idx), indices=self.indices[idx].copy(),
                          corners=self.corners[idx].copy(), windows=self.windows[idx].copy(),
                          missing=self.missing)

    @classmethod
    def from_corners(cls, corners: Iterable[NDArray[Any]], *, board: Board, image_size: tuple[int, int],
                     names: Sequence[str] | None = None) -> BoardViews:
        """Views from corners found elsewhere (e.g. iai_kinect2 ``*_points.yaml`` files), in board order."""
        arrs = [np.asarray(c, dtype=np.float32).reshape(-1, 2) for c in corners]
        for i, a in enumerate(arrs):
            if a.shape[0] != board.corner_count:
                raise CalibrationError(f"corners of view {i}", f"{a.shape[0]} points",
                                       f"{board.corner_count} ({board.label} board)")
        labels = tuple(names) if names is not None else tuple(f"view{i}" for i in range(len(arrs)))
        stack = np.stack(arrs) if arrs else np.zeros((0, board.corner_count, 2), np.float32)
        return cls(board=board, image_size=image_size, names=labels,
                   indices=np.arange(len(arrs), dtype=np.int64), corners=stack,
                   windows=np.zeros(len(arrs), dtype=np.int64))


def collect_images(inputs: Sequence[str | Path]) -> tuple[Path, ...]:
    """Image files from paths, folders (their image files, sorted) and glob patterns, in order."""
    found: list[Path] = []
    for item in inputs:
        p = Path(item)
        if p.is_dir():
            matches = sorted(q for q in p.iterdir() if q.is_file() and q.suffix.lower() in IMAGE_SUFFIXES)
        elif p.is_file():
            matches = [p]
        else:
            matches = sorted(Path(m) for m in glob.glob(str(item), recursive=True) if Path(m).is_file())
        if not matches:
            raise CalibrationError(f"images {str(item)!r}", "no such file, no image files in the "
                                   "folder, or a pattern matching nothing",
                                   "image files, folders of images, or glob patterns such as 'left*.jpg'")
        found.extend(m for m in matches if m not in found)
    if not found:
        raise CalibrationError("images", "no image arguments", "one or more image files, folders or globs")
    return tuple(found)


def load_gray(path: str | Path) -> NDArray[np.uint8]:
    """An image file as 8-bit grayscale (color converted, 16-bit IR stretched to 8 bits)."""
    p = Path(path)
    try:
        data = np.fromfile(p, dtype=np.uint8)
    except OSError as err:
        raise CalibrationError(f"image {p}", f"unreadable file ({err.strerror})", IMAGE_ACCEPTED) from err
    img = cv2.imdecode(data, cv2.IMREAD_UNCHANGED) if data.size else None
    if img is None:
        raise CalibrationError(f"image {p}", f"{data.size} bytes OpenCV cannot decode", IMAGE_ACCEPTED)
    if img.ndim == 3:
        code = cv2.COLOR_BGRA2GRAY if img.shape[2] == 4 else cv2.COLOR_BGR2GRAY
        img = cv2.cvtColor(img, code)
    if img.dtype == np.uint16:
        lo, hi = np.percentile(img, STRETCH_PERCENTILES)
        scale = UINT8_MAX / max(float(hi - lo), 1.0)
        img = np.clip((img.astype(np.float32) - float(lo)) * scale, 0, UINT8_MAX).astype(np.uint8)
    if img.dtype != np.uint8:
        raise CalibrationError(f"image {p}", f"{img.dtype} samples", IMAGE_ACCEPTED)
    return np.ascontiguousarray(img)


def _min_spacing(corners: NDArray[np.float32], board: Board) -> float:
    grid = corners.reshape(board.rows, board.cols, 2)
    along = np.linalg.norm(np.diff(grid, axis=1), axis=2).min()
    across = np.linalg.norm(np.diff(grid, axis=0), axis=2).min()
    return float(min(along, across))


def _canonical(corners: NDArray[np.float32]) -> NDArray[np.float32]:
    d = corners[-1] - corners[0]
    return corners[::-1].copy() if float(d[0] + d[1]) < 0 else corners


def find_corners(gray: NDArray[np.uint8], board: Board, *, detector: Detector = Detector.CLASSIC,
                 subpix_window: int = DEFAULT_SUBPIX_WINDOW) -> tuple[NDArray[np.float32], int] | None:
    """The board's (cols*rows, 2) corners in ``gray`` and the refinement half-window, or None."""
    if detector is Detector.SB:
        sb_flags = cv2.CALIB_CB_NORMALIZE_IMAGE | cv2.CALIB_CB_EXHAUSTIVE | cv2.CALIB_CB_ACCURACY
        ok, found = cv2.findChessboardCornersSB(gray, board.pattern_size, flags=sb_flags)
        if not ok:
            return None
        return _canonical(np.asarray(found, np.float32).reshape(-1, 2)), 0
    flags = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
    ok, found = cv2.findChessboardCorners(gray, board.pattern_size, flags=flags)
    if not ok:
        return None
    corners = np.asarray(found, np.float32).reshape(-1, 2)
    window = max(MIN_SUBPIX_WINDOW, min(subpix_window, math.ceil(_min_spacing(corners, board) / 2)))
    criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, SUBPIX_ITERATIONS, SUBPIX_EPS_PX)
    refined = cv2.cornerSubPix(gray, corners.reshape(-1, 1, 2), (window, window), (-1, -1), criteria)
    return _canonical(np.asarray(refined, np.float32).reshape(-1, 2)), window


def _size_error(sizes: dict[tuple[int, int], list[str]]) -> CalibrationError:
    parts = [f"{w}x{h} ({len(v)} image{'s' if len(v) > 1 else ''}, e.g. {v[0]})"
             for (w, h), v in sorted(sizes.items(), key=lambda kv: -len(kv[1]))]
    return CalibrationError("image sizes", " and ".join(parts),
                            "images of one size (one camera, one resolution) per calibration")


def detect_board(paths: Sequence[str | Path], board: Board, *, detector: Detector = Detector.CLASSIC,
                 subpix_window: int = DEFAULT_SUBPIX_WINDOW, progress: bool | None = False,
                 desc: str = "corners") -> BoardViews:
    """Find the board in every image; the views where it was found (a tqdm bar over images).

    ``progress``: True shows the bar, False hides it, None shows it on a terminal only.
    Raises :class:`CalibrationError` for no images, an unreadable image, mixed image sizes, or
    a board found in none of the images.
    """
    if not paths:
        raise CalibrationError("images", "an empty list", "one or more calibration images")
    if isinstance(subpix_window, bool) or not isinstance(subpix_window, int) or subpix_window < 1:
        raise ValidationError("subpix_window", subpix_window, "an integer half-window >= 1 (pixels)")
    det = Detector(detector)
    sizes: dict[tuple[int, int], list[str]] = {}
    names: list[str] = []
    indices: list[int] = []
    corners: list[NDArray[np.float32]] = []
    windows: list[int] = []
    missing: list[str] = []
    for i, path in enumerate(tqdm(paths, desc=desc, unit="img", disable=None if progress is None
                                  else not progress)):
        gray = load_gray(path)
        sizes.setdefault((gray.shape[1], gray.shape[0]), []).append(str(path))
        if len(sizes) > 1:
            continue  # an error once all images are read (to name every size): skip the detection
        hit = find_corners(gray, board, detector=det, subpix_window=subpix_window)
        if hit is None:
            missing.append(str(path))
            continue
        names.append(str(path))
        indices.append(i)
        corners.append(hit[0])
        windows.append(hit[1])
    if len(sizes) > 1:
        raise _size_error(sizes)
    if not names:
        raise CalibrationError(f"{board.label} board", f"not found in any of the {len(paths)} images "
                               f"(e.g. {paths[0]})",
                               f"images showing the whole board with {board.cols}x{board.rows} inner "
                               "corners (--board counts inner corners, not squares)")
    return BoardViews(board=board, image_size=next(iter(sizes)), names=tuple(names),
                      indices=np.asarray(indices, np.int64), corners=np.stack(corners),
                      windows=np.asarray(windows, np.int64), missing=tuple(missing))


def larger_board(paths: Sequence[str | Path], board: Board, *,
                 detector: Detector = Detector.CLASSIC) -> tuple[Board, str] | None:
    """The largest board, grown one inner corner at a time from ``board``, found in one of
    the first ``BOARD_CHECK_VIEWS`` images of ``paths`` (images where ``board`` was found),
    with that image; None when none is larger: ``board`` is the whole board, not a part."""
    for path in paths[:BOARD_CHECK_VIEWS]:
        gray, found = load_gray(path), board
        grown = True
        while grown:
            grown = False
            for bigger in (Board(cols=found.cols + 1, rows=found.rows, square_m=board.square_m),
                           Board(cols=found.cols, rows=found.rows + 1, square_m=board.square_m)):
                if find_corners(gray, bigger, detector=detector) is not None:
                    found, grown = bigger, True
                    break
        if found != board:
            return found, str(path)
    return None
