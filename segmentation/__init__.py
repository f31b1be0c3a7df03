"""Pixels and depth to object regions and their 3D measurement (no network, no model).

What it holds:

- the shared base of every package: :mod:`segmentation.core` (the root error, settings in
  TOML and atomic writes, read-only arrays, time units);
- frames and their files: :mod:`~segmentation.frame` (``Frame``, ``Intrinsics``),
  :mod:`~segmentation.loaders` (color + depth files), :mod:`~segmentation.folder_recording`
  (our recording folder format), :mod:`~segmentation.registration` (depth to color);
- segmentation: :mod:`~segmentation.segment` (presets, ``Segmenter`` for video), the
  ``seed`` preset (:mod:`~segmentation.seed`, the original pipeline) and the ``rgbd`` preset
  (:mod:`~segmentation.rgbd` and its stages: plane, supports, objects3d, depthmaps, pieces,
  colorcues, colorpath, fragments), :mod:`~segmentation.regions` (``Regions``, crops);
- measurement: :mod:`~segmentation.measure` (distance and 3D position per region);
- pictures and scores: :mod:`~segmentation.annotate`, :mod:`~segmentation.debugviews`,
  :mod:`~segmentation.evaluate`;
- two sub-packages of their own: :mod:`segmentation.calibration` (camera calibration from
  checkerboards) and :mod:`segmentation.synthetic` (generated tabletop scenes with truth).
"""

from segmentation.core.errors import (
    ConfigError,
    FormatError,
    RgbdDetectError,
    SegmentationError,
    ValidationError,
)
from segmentation.frame import ChannelOrder, DepthUnit, Frame, Intrinsics, depth_to_metres
from segmentation.regions import Regions, crop_square, square_from_box

__all__ = [
    "ChannelOrder",
    "ConfigError",
    "DepthUnit",
    "FormatError",
    "Frame",
    "Intrinsics",
    "Regions",
    "RgbdDetectError",
    "SegmentationError",
    "ValidationError",
    "crop_square",
    "depth_to_metres",
    "square_from_box",
]
