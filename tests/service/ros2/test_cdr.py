"""ROS 2 images and camera info to and from CDR (no network)."""

from __future__ import annotations

import numpy as np
import pytest

from segmentation.core.errors import FormatError, ValidationError
from segmentation.frame import ChannelOrder, Intrinsics
from service.ros2 import cdr
from tests.service.ros2.published import NS, ROS


def test_images_and_camera_info_decode() -> None:
    rng = np.random.default_rng(0)
    rgb = rng.integers(0, 256, (5, 7, 3), dtype=np.uint8)
    msg = cdr.image_message(rgb, "rgb8", stamp_ns=3 * NS + 5, frame_id="f")
    back = cdr.deserialize(cdr.serialize(msg, cdr.IMAGE), cdr.IMAGE)
    color, order = cdr.color_from_image(back)
    assert order is ChannelOrder.RGB and np.array_equal(color, rgb)
    assert cdr.peek_stamp_ns(cdr.serialize(msg, cdr.IMAGE)) == 3 * NS + 5
    padded = ROS.types[cdr.IMAGE](header=msg.header, height=2, width=3, encoding="16UC1", is_bigendian=1,
                                  step=8, data=np.frombuffer(np.array([[1, 2, 3, 0], [4, 5, 0, 9]], ">u2")
                                                             .tobytes(), np.uint8))
    depth = cdr.depth_from_image(padded)
    assert np.allclose(depth, [[0.001, 0.002, 0.003], [0.004, 0.005, np.nan]], equal_nan=True)
    with pytest.raises(ValidationError, match="yuv422"):
        cdr.color_from_image(ROS.types[cdr.IMAGE](header=msg.header, height=1, width=1, encoding="yuv422",
                                                  is_bigendian=0, step=2, data=np.zeros(2, np.uint8)))
    intr = Intrinsics(500.0, 510.0, 319.5, 239.5, 640, 480, (0.1, -0.2, 0.0, 0.0, 0.01))
    info = cdr.deserialize(cdr.serialize(cdr.camera_info_message(intr, stamp_ns=0, frame_id="f"),
                                         cdr.CAMERA_INFO), cdr.CAMERA_INFO)
    assert cdr.intrinsics_from_camera_info(info, width=640, height=480) == intr
    assert cdr.intrinsics_from_camera_info(info, width=320, height=240).fx == pytest.approx(250.0)
    with pytest.raises(FormatError):
        cdr.deserialize(b"\x00\x01\x00\x00\x01", cdr.IMAGE)
