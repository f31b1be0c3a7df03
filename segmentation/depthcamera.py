"""Color + depth pairs whose depth is not registered to color: register them on loading.

Raw Kinect v1 dumps (NYU Depth v2's raw frames), a RealSense recording without its
``aligned_depth_to_color`` stream, or any rig of a separate depth camera: the depth image sits in
the depth camera's view (often a different size), some centimetres beside the color camera.
Used as if it were registered, a depth edge lands 10-25 px beside the color edge it belongs to,
and objects lose their depth (the NYU test frame: edge alignment 0.39 unregistered, 0.68
registered with the NYU toolbox's calibration; 2 labelled objects found instead of 4).

A :class:`DepthCamera` names the depth camera's intrinsics and the rigid transform
``depth_to_color`` (``p_color = depth_to_color @ p_depth``, metres);
:func:`load_unregistered_frame` reads the pair and registers the depth into the color image
with :func:`segmentation.registration.register_depth` (nearest surface per color pixel,
occlusion shadows left without depth).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from segmentation.calibration.camera_io import read_extrinsic
from segmentation.core.errors import ValidationError
from segmentation.frame import DepthUnit, Frame, Intrinsics
from segmentation.loaders import (
    DepthFileEncoding,
    PathLike,
    check_intrinsics_size,
    read_color,
    read_depth,
    read_intrinsics,
)
from segmentation.registration import register_depth, validate_transform

__all__ = ["DepthCamera", "load_unregistered_frame", "read_depth_camera"]

logger = logging.getLogger(__name__)
#: registered depth covering less than this share of the raw depth's valid pixels is warned of
#: as a likely wrong transform (NYU, registered right: 79 % against 93 % valid raw, 0.85)
MIN_COVERAGE = 0.5


@dataclass(frozen=True, slots=True, kw_only=True)
class DepthCamera:
    """The depth camera of an unregistered pair.

    intrinsics: the depth image's pinhole intrinsics (with its OpenCV distortion, if any);
    depth_to_color: (4, 4) rigid transform of depth-camera points into the color camera, metres.
    """

    intrinsics: Intrinsics
    depth_to_color: NDArray[np.float64]

    def __post_init__(self) -> None:
        if not isinstance(self.intrinsics, Intrinsics):
            raise ValidationError("depth_camera.intrinsics", type(self.intrinsics).__name__,
                                  "an Intrinsics")
        m = np.array(validate_transform(self.depth_to_color), dtype=np.float64)
        m.flags.writeable = False
        object.__setattr__(self, "depth_to_color", m)


def read_depth_camera(intrinsics: Intrinsics | PathLike, extrinsic: str | Path) -> DepthCamera:
    """A :class:`DepthCamera` from an intrinsics file (or :class:`Intrinsics`) and an extrinsic
    file (:func:`segmentation.calibration.read_extrinsic`) holding ``depth_to_color``, or its
    inverse ``color_to_depth``."""
    intr = intrinsics if isinstance(intrinsics, Intrinsics) else read_intrinsics(intrinsics)
    ext = read_extrinsic(extrinsic, source="depth", target="color")
    return DepthCamera(intrinsics=intr, depth_to_color=ext.matrix)


def load_unregistered_frame(
    color_path: PathLike, depth_path: PathLike, *, unit: DepthFileEncoding | DepthUnit | str,
    intrinsics: Intrinsics, depth_camera: DepthCamera, timestamp_ns: int = 0, sequence: int = 0,
    source: str = "default", pose: NDArray[np.float64] | None = None,
) -> Frame:
    """Read a color image and an unregistered depth image and return a registered :class:`Frame`.

    ``intrinsics`` are the color camera's (the frame's); the depth image must have the size
    that ``depth_camera.intrinsics`` state.  Color pixels that no depth pixel sees have no depth.
    """
    depth = read_depth(depth_path, unit)  # checks the unit first
    color = read_color(color_path)
    check_intrinsics_size(intrinsics, color, color_path)
    di = depth_camera.intrinsics
    if depth.shape != (di.height, di.width):
        raise ValidationError(f"depth file {Path(depth_path)}", f"size {depth.shape[1]}x{depth.shape[0]}",
                              f"the depth camera's size {di.width}x{di.height} (its intrinsics)")
    registered = register_depth(depth, depth_intrinsics=di, color_intrinsics=intrinsics,
                                depth_to_color=depth_camera.depth_to_color)
    raw_valid = float(np.mean(np.isfinite(depth) & (depth > 0)))
    covered = float(np.mean(np.isfinite(registered)))
    if covered < MIN_COVERAGE * raw_valid:
        logger.warning("%s: the registered depth covers %.0f%% of the color image, the raw depth "
                       "had %.0f%% valid: check the depth camera's transform (metres, and "
                       "depth_to_color rather than its inverse)", Path(depth_path), 100 * covered,
                       100 * raw_valid)
    return Frame(color, registered, intrinsics, timestamp_ns=timestamp_ns, sequence=sequence,
                 source=source, pose=pose)
