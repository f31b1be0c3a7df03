"""Settings of the ROS 2 side of the service: key style, topics and synchronisation.

Loaded from a TOML file (a ``[ros2]`` table, or the keys at the top level) with
:func:`load_ros2_settings`; see docs/ros2.md for an example and the resulting Zenoh keys.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from typing import Any, Literal

from segmentation.core.errors import ConfigError, ValidationError
from segmentation.core.settings import from_mapping, load_toml
from segmentation.core.units import NS_PER_S
from service.ros2.cdr import Distro
from service.ros2.keys import KeyStyle, fully_qualified

__all__ = ["Ros2Settings", "load_ros2_settings"]

MAX_DOMAIN_ID = 232
"""Largest ROS_DOMAIN_ID ROS 2 accepts."""


@dataclass(frozen=True, slots=True, kw_only=True)
class Ros2Settings:
    """One ROS 2 camera in, its detections out."""

    style: KeyStyle = KeyStyle.RMW_ZENOH
    """rmw_zenoh: talk to ROS 2 nodes running rmw_zenoh_cpp (keys carry domain, type and type
    hash; samples carry rmw_zenoh's attachment).  bridge: talk through zenoh-bridge-ros2dds
    (key = topic without the leading slash)."""
    distro: Distro = Distro.JAZZY
    """Message definitions and type hashes: jazzy (also right for Kilted and Rolling: the
    sensor_msgs and vision_msgs types are unchanged) or humble (rmw_zenoh's humble port puts
    TypeHashNotSupported where the hash goes)."""
    domain_id: int = 0
    """ROS_DOMAIN_ID, the first key chunk in rmw_zenoh style (unused by the bridge style)."""
    namespace: str = ""
    """Put in front of every topic below: the robot's namespace with rmw_zenoh, the bridge's
    ``namespace`` setting with zenoh-bridge-ros2dds; empty for none."""
    color_topic: str = "/camera/color/image_raw"
    """sensor_msgs/Image, encoding rgb8, bgr8, rgba8, bgra8 or mono8."""
    depth_topic: str = "/camera/aligned_depth_to_color/image_raw"
    """sensor_msgs/Image registered to the color image: 16UC1 or mono16 (mm) or 32FC1 (m).
    A different resolution is resized (nearest neighbour) to the color image's."""
    info_topic: str = "/camera/color/camera_info"
    """sensor_msgs/CameraInfo of the color camera (K, D; scaled if its size differs)."""
    detections_3d_topic: str = "/rgbd_detect/detections_3d"
    """vision_msgs/Detection3DArray out; empty = not published."""
    detections_2d_topic: str = "/rgbd_detect/detections_2d"
    """vision_msgs/Detection2DArray out; empty = not published."""
    slop_s: float = 0.03
    """Largest stamp difference (s) between the color image and its depth (and info): larger
    pairs frames of an unsynchronised camera, smaller drops frames whose stamps jitter."""
    queue_size: int = 10
    """Messages kept per input while waiting for their partners."""
    info_sync: Literal["stamp", "latest"] = "stamp"
    """stamp: camera info is matched by stamp like depth; latest: the newest camera info is
    used whatever its stamp (drivers that publish it latched or slower than the images)."""
    source: str = ""
    """Frame.source of the frames (the tracker's and the sinks' key); empty = the fully
    qualified color topic without its leading slash."""
    node_name: str = "rgbd_detect"
    """ROS node name in the rmw_zenoh graph tokens."""
    liveliness: bool = True
    """rmw_zenoh style: declare graph tokens (node, subscriptions, publishers), so
    ``ros2 node list`` and ``ros2 topic list/info`` on the ROS side see this service."""

    def __post_init__(self) -> None:
        try:
            object.__setattr__(self, "style", KeyStyle(self.style))
            object.__setattr__(self, "distro", Distro(self.distro))
        except ValueError as err:
            raise ConfigError(f"ros2: {err}") from err
        if isinstance(self.domain_id, bool) or not isinstance(self.domain_id, int) \
                or not 0 <= self.domain_id <= MAX_DOMAIN_ID:
            raise ConfigError(f"ros2.domain_id: got {self.domain_id!r}; accepted: 0 to {MAX_DOMAIN_ID}")
        try:
            fully_qualified("x", self.namespace)
            for name in ("color_topic", "depth_topic", "info_topic"):
                fully_qualified(getattr(self, name), self.namespace)
            for name in ("detections_3d_topic", "detections_2d_topic"):
                if getattr(self, name):
                    fully_qualified(getattr(self, name), self.namespace)
        except ValidationError as err:
            raise ConfigError(f"ros2.{err}") from err
        if not (self.detections_3d_topic or self.detections_2d_topic):
            raise ConfigError("ros2.detections_3d_topic, ros2.detections_2d_topic: both empty; "
                              "accepted: at least one output topic")
        if not math.isfinite(self.slop_s) or self.slop_s < 0:
            raise ConfigError(f"ros2.slop_s: got {self.slop_s!r}; accepted: seconds >= 0")
        if self.queue_size < 1:
            raise ConfigError(f"ros2.queue_size: got {self.queue_size!r}; accepted: an integer >= 1")
        if not self.source:
            object.__setattr__(self, "source", fully_qualified(self.color_topic, self.namespace)[1:])

    @property
    def slop_ns(self) -> int:
        return round(self.slop_s * NS_PER_S)


def load_ros2_settings(path: str | os.PathLike[str] | None = None,
                       overrides: dict[str, Any] | None = None) -> Ros2Settings:
    """Settings from a TOML file's ``[ros2]`` table, ``overrides`` on top.

    A file without a ``[ros2]`` table holds the settings at its top level; with one, the other
    tables (``[service]``, ...) are left to their own loaders."""
    data: dict[str, Any] = dict(load_toml(path)) if path else {}
    if "ros2" in data:
        if not isinstance(data["ros2"], dict):
            raise ConfigError(f"{path}: ros2 is not a table")
        data = dict(data["ros2"])
    data.update(overrides or {})
    return from_mapping(Ros2Settings, data, prefix="ros2.")
