"""Key expressions, type hashes and the rmw_zenoh attachment against the published ROS 2
formats (no network)."""

from __future__ import annotations

import pytest
from zenoh.ext import Int64, z_serialize

from segmentation.core.errors import FormatError, ValidationError
from service.ros2 import Attachment, cdr
from service.ros2.keys import fully_qualified, liveliness_key, subscription_key, topic_key
from tests.service.ros2.published import (
    BRIDGE_KEYS,
    DET2D_HASH,
    DET3D_HASH,
    IMAGE_HASH,
    INFO_HASH,
    RMW_KEYS,
)


def test_keys_and_type_hashes_match_ros() -> None:
    assert cdr.type_hash(cdr.IMAGE) == IMAGE_HASH and cdr.type_hash(cdr.CAMERA_INFO) == INFO_HASH
    assert cdr.type_hash(cdr.DETECTION_3D_ARRAY) == DET3D_HASH
    assert cdr.type_hash(cdr.DETECTION_2D_ARRAY) == DET2D_HASH
    assert cdr.type_hash(cdr.DETECTION_3D_ARRAY, "humble") == "TypeHashNotSupported"
    assert topic_key("/camera/color/image_raw", cdr.IMAGE, style="rmw_zenoh",
                     type_hash=IMAGE_HASH) == RMW_KEYS["color"]
    assert subscription_key("camera/color/camera_info/", cdr.CAMERA_INFO, style="rmw_zenoh", domain_id=5,
                            namespace="/robot1") == \
        "5/robot1/camera/color/camera_info/sensor_msgs::msg::dds_::CameraInfo_/*"
    assert topic_key("/rgbd_detect/detections_3d", cdr.DETECTION_3D_ARRAY, style="bridge",
                     namespace="bot1") == BRIDGE_KEYS["det3d"]
    assert fully_qualified("a/b", "") == "/a/b"
    for bad in ("/a//b", "/a/*", "", "/1a"):
        with pytest.raises(ValidationError):
            fully_qualified(bad)
    assert liveliness_key(domain_id=0, zid="z", node_id=0, entity_id=0, kind="NN",
                          node_name="n", namespace="/ns") == "@ros2_lv/0/z/0/0/NN/%/%ns/n"


def test_attachment_formats() -> None:
    gid = bytes(range(16))
    a = Attachment(7, 1_700_000_000_123, gid)
    assert a.encode() == z_serialize((Int64(7), Int64(1_700_000_000_123), gid)).to_bytes()
    assert Attachment.decode(a.encode()) == a
    keyed = z_serialize(("sequence_number", Int64(7), "source_timestamp", Int64(1_700_000_000_123),
                         "source_gid", gid)).to_bytes()
    assert Attachment.decode(keyed) == a
    with pytest.raises(FormatError):
        Attachment.decode(b"\x01\x02")
