"""Live cameras as frame sources, each through its vendor's SDK (an optional extra).

:mod:`service.camera.realsense` reads an Intel RealSense camera, or an SDK-recorded ``.bag``
played back through the same SDK code path, with ``pyrealsense2`` (``rgbd-detect[realsense]``).
The SDK is imported only when a camera is opened, so the rest of rgbd-detect runs without it.
See docs/camera.md.
"""

from __future__ import annotations

from segmentation.core.errors import RgbdDetectError

__all__ = ["CameraError"]


class CameraError(RgbdDetectError):
    """A camera could not be opened or stopped delivering frames, or its SDK is missing."""
