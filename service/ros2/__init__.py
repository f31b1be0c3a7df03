"""ROS 2 messages and keys without ROS installed (no Zenoh here): CDR images, camera info and
vision_msgs detections, the key expressions of both ROS 2 key styles (rmw_zenoh and
zenoh-bridge-ros2dds), the approximate-time sync and the settings.  The bridge that speaks
them over Zenoh is :mod:`service.net.ros2_bridge`.  See docs/ros2.md.
"""

from service.ros2.cdr import Distro
from service.ros2.keys import Attachment, KeyStyle
from service.ros2.settings import Ros2Settings, load_ros2_settings

__all__ = ["Attachment", "Distro", "KeyStyle", "Ros2Settings", "load_ros2_settings"]
