"""ROS 2 over Zenoh without ROS installed: camera topics in, vision_msgs detections out.

Two key styles are spoken: rmw_zenoh (ROS 2 nodes using the Zenoh middleware) and
zenoh-bridge-ros2dds (DDS nodes behind the Zenoh bridge).  See docs/ros2.md.
"""

from service.ros2.bridge import Ros2Bridge, Ros2Stats
from service.ros2.cdr import Distro
from service.ros2.keys import Attachment, KeyStyle
from service.ros2.settings import Ros2Settings, load_ros2_settings

__all__ = ["Attachment", "Distro", "KeyStyle", "Ros2Bridge", "Ros2Settings", "Ros2Stats",
           "load_ros2_settings"]
