"""The published ROS 2 wire formats the tests check against: type hashes as ROS's own
generator embeds them in sensor_msgs and vision_msgs, and literal key expressions."""

from __future__ import annotations

from typing import Any

from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from service.ros2 import cdr

IMAGE_HASH = "RIHS01_d31d41a9a4c4bc8eae9be757b0beed306564f7526c88ea6a4588fb9582527d47"
INFO_HASH = "RIHS01_b3dfd68ff46c9d56c80fd3bd4ed22c7a4ddce8c8348f2f59c299e73118e7e275"
DET3D_HASH = "RIHS01_793f5eab9595ac1c0da07873cc859db42eae51f0ee76056db8562515d830e018"
DET2D_HASH = "RIHS01_214274120007f4a683866481336b70310268cfa107aebe9d594a6acf75bda968"
RMW_KEYS = {
    "color": f"0/camera/color/image_raw/sensor_msgs::msg::dds_::Image_/{IMAGE_HASH}",
    "depth": f"0/camera/aligned_depth_to_color/image_raw/sensor_msgs::msg::dds_::Image_/{IMAGE_HASH}",
    "info": f"0/camera/color/camera_info/sensor_msgs::msg::dds_::CameraInfo_/{INFO_HASH}",
    "det3d": f"0/rgbd_detect/detections_3d/vision_msgs::msg::dds_::Detection3DArray_/{DET3D_HASH}",
    "det2d": f"0/rgbd_detect/detections_2d/vision_msgs::msg::dds_::Detection2DArray_/{DET2D_HASH}",
}
BRIDGE_KEYS = {  # zenoh-bridge-ros2dds run with namespace "bot1"
    "color": "bot1/camera/color/image_raw",
    "depth": "bot1/camera/aligned_depth_to_color/image_raw",
    "info": "bot1/camera/color/camera_info",
    "det3d": "bot1/rgbd_detect/detections_3d",
    "det2d": "bot1/rgbd_detect/detections_2d",
}
NS = 1_000_000_000


def _ros_typestore() -> Any:
    """What a ROS 2 Jazzy machine with vision_msgs installed knows."""
    ts = get_typestore(Stores.ROS2_JAZZY)
    types: dict[str, Any] = {}
    for path in sorted((cdr.MSG_DIR / "vision_msgs").glob("*.msg")):
        types.update(get_types_from_msg(path.read_text(), f"vision_msgs/msg/{path.stem}"))
    ts.register(types)
    return ts


ROS = _ros_typestore()
