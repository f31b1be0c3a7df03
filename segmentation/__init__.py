"""Pixels and depth to object regions and their 3D measurement (no network, no model)."""

from segmentation.errors import (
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
