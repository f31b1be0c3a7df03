"""CDR messages with the ``rosbags`` type store: images, camera info and vision_msgs detections.

The type store of a ROS 2 distribution comes from ``rosbags``; vision_msgs (4.x, as shipped
for Humble and Jazzy) is registered from the ``.msg`` files in ``msg/vision_msgs`` beside this
module.  Type hashes are REP-2011 RIHS01 hashes computed by ``rosbags`` from the definitions
(they match the hashes ROS's own generator embeds, e.g. ``sensor_msgs/msg/Image`` =
``RIHS01_d31d41a9...``); Humble has none and rmw_zenoh uses ``TypeHashNotSupported`` there.
"""

from __future__ import annotations

import functools
import struct
from enum import StrEnum
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray
from rosbags.serde import SerdeError
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

from segmentation.core.errors import FormatError, ValidationError
from segmentation.core.units import NS_PER_S
from segmentation.frame import ChannelOrder, DepthUnit, Intrinsics, depth_to_metres
from service.detections import Detections
from service.ros.images import raw_pixels
from service.ros2.keys import HUMBLE_TYPE_HASH

__all__ = [
    "CAMERA_INFO",
    "DETECTION_2D_ARRAY",
    "DETECTION_3D_ARRAY",
    "IMAGE",
    "MSG_DIR",
    "VISION_MSGS",
    "Distro",
    "camera_info_message",
    "color_from_image",
    "depth_from_image",
    "deserialize",
    "detection2d_array",
    "detection3d_array",
    "image_message",
    "intrinsics_from_camera_info",
    "peek_stamp_ns",
    "serialize",
    "stamp_ns_of",
    "type_hash",
    "typestore",
]

IMAGE = "sensor_msgs/msg/Image"
CAMERA_INFO = "sensor_msgs/msg/CameraInfo"
DETECTION_3D_ARRAY = "vision_msgs/msg/Detection3DArray"
DETECTION_2D_ARRAY = "vision_msgs/msg/Detection2DArray"
MSG_DIR = Path(__file__).parent / "msg"
"""Folder of the bundled message definitions (``<package>/<Type>.msg``)."""
VISION_MSGS = ("Point2D", "Pose2D", "BoundingBox2D", "BoundingBox3D", "ObjectHypothesis",
               "ObjectHypothesisWithPose", "Detection2D", "Detection2DArray", "Detection3D",
               "Detection3DArray")
_CDR_HEADER = 4  # encapsulation: 0x00 0x01 (CDR little endian) or 0x00 0x00 (big), options
_STAMP = struct.Struct("<iI")
_STAMP_BE = struct.Struct(">iI")
#: image encodings read as color: encoding -> (channel order, conversion to 3 channels); the
#: pixels themselves are read by service.ros.images.raw_pixels
_COLOR_ENCODINGS: dict[str, tuple[ChannelOrder, int | None]] = {
    "rgb8": (ChannelOrder.RGB, None),
    "bgr8": (ChannelOrder.BGR, None),
    "rgba8": (ChannelOrder.RGB, cv2.COLOR_RGBA2RGB),
    "bgra8": (ChannelOrder.BGR, cv2.COLOR_BGRA2BGR),
    "mono8": (ChannelOrder.BGR, cv2.COLOR_GRAY2BGR),
}
#: depth encodings: encoding -> unit of the samples
_DEPTH_ENCODINGS: dict[str, DepthUnit] = {
    "16UC1": DepthUnit.MM,
    "mono16": DepthUnit.MM,
    "32FC1": DepthUnit.M,
}
_IDENTITY_QUATERNION = (0.0, 0.0, 0.0, 1.0)
_POSE_COVARIANCE_SIZE = 36
_DISTORTION_MODELS = ("plumb_bob", "rational_polynomial", "")


class Distro(StrEnum):
    """ROS 2 distribution whose message definitions and type hashes are used."""

    HUMBLE = "humble"
    JAZZY = "jazzy"


_STORES = {Distro.HUMBLE: Stores.ROS2_HUMBLE, Distro.JAZZY: Stores.ROS2_JAZZY}


@functools.cache
def typestore(distro: Distro | str = Distro.JAZZY) -> Typestore:
    """The distro's type store with vision_msgs registered (built once per distro)."""
    store = get_typestore(_STORES[Distro(distro)])
    folder = MSG_DIR / "vision_msgs"
    types: dict[str, Any] = {}
    for name in VISION_MSGS:
        path = folder / f"{name}.msg"
        if not path.is_file():
            raise FormatError(f"vision_msgs definition {path} is missing (package data not installed?)")
        types.update(get_types_from_msg(path.read_text(encoding="utf-8"), f"vision_msgs/msg/{name}"))
    store.register(types)
    return store


@functools.cache
def type_hash(msgtype: str, distro: Distro | str = Distro.JAZZY) -> str:
    """The type-hash chunk rmw_zenoh uses for ``msgtype``: RIHS01_... or TypeHashNotSupported."""
    if Distro(distro) is Distro.HUMBLE:
        return HUMBLE_TYPE_HASH
    return typestore(distro).hash_rihs01(msgtype)


def serialize(msg: object, msgtype: str, distro: Distro | str = Distro.JAZZY) -> bytes:
    """CDR (little endian, with its 4-byte encapsulation header) of ``msg``."""
    return bytes(typestore(distro).serialize_cdr(msg, msgtype, little_endian=True))


def deserialize(data: bytes | memoryview, msgtype: str, distro: Distro | str = Distro.JAZZY) -> Any:
    """A message object from CDR bytes; undecodable bytes raise FormatError."""
    try:
        return typestore(distro).deserialize_cdr(data, msgtype)
    except (SerdeError, AssertionError, IndexError) as err:
        raise FormatError(f"{msgtype}: {len(data)} bytes are not valid CDR ({err})") from err


def peek_stamp_ns(data: bytes | memoryview) -> int:
    """``header.stamp`` in ns of a CDR message whose first field is a std_msgs/Header, unparsed."""
    if len(data) < _CDR_HEADER + _STAMP.size or data[0] != 0 or data[1] not in (0, 1):
        raise FormatError(f"not a CDR message with a header ({len(data)} bytes)")
    sec, nsec = (_STAMP if data[1] else _STAMP_BE).unpack_from(data, _CDR_HEADER)
    return int(sec) * NS_PER_S + int(nsec)


def stamp_ns_of(header: Any) -> int:
    """Nanoseconds of a std_msgs/Header's stamp."""
    return int(header.stamp.sec) * NS_PER_S + int(header.stamp.nanosec)


def _header(stamp_ns: int, frame_id: str, distro: Distro | str) -> Any:
    t = typestore(distro).types
    sec, nsec = divmod(int(stamp_ns), NS_PER_S)
    return t["std_msgs/msg/Header"](stamp=t["builtin_interfaces/msg/Time"](sec=sec, nanosec=nsec),
                                    frame_id=frame_id)


# ---------------------------------------------------------------- sensor_msgs in
def color_from_image(msg: Any) -> tuple[NDArray[np.uint8], ChannelOrder]:
    """(H, W, 3) uint8 pixels and their channel order of an rgb8/bgr8/rgba8/bgra8/mono8 Image."""
    spec = _COLOR_ENCODINGS.get(str(msg.encoding))
    if spec is None:
        raise ValidationError("color.encoding", repr(msg.encoding), ", ".join(_COLOR_ENCODINGS))
    order, conversion = spec
    arr, _ = raw_pixels(msg, "color")
    if conversion is not None:
        arr = cv2.cvtColor(arr, conversion)
    return arr, order


def depth_from_image(msg: Any) -> NDArray[np.float32]:
    """(H, W) float32 metres (NaN = no reading) of a 16UC1/mono16 (mm) or 32FC1 (m) Image."""
    spec = _DEPTH_ENCODINGS.get(str(msg.encoding))
    if spec is None:
        raise ValidationError("depth.encoding", repr(msg.encoding), ", ".join(_DEPTH_ENCODINGS))
    return depth_to_metres(raw_pixels(msg, "depth")[0], spec)


def intrinsics_from_camera_info(msg: Any, *, width: int, height: int) -> Intrinsics:
    """Intrinsics of the ``width`` x ``height`` image from CameraInfo K and D (scaled when the
    image size differs from the calibrated one; distortion kept for plumb_bob and
    rational_polynomial, dropped for other models and all-zero D)."""
    k = np.asarray(msg.k, dtype=np.float64).reshape(3, 3)
    if not np.isfinite(k).all() or k[0, 0] <= 0 or k[1, 1] <= 0:
        raise ValidationError("camera_info.k", k.ravel().tolist(), "fx, fy > 0 (an uncalibrated "
                              "camera publishes K = 0)")
    d = tuple(float(x) for x in np.asarray(msg.d, dtype=np.float64))
    if str(msg.distortion_model) not in _DISTORTION_MODELS or not any(d):
        d = ()
    cw, ch = int(msg.width) or width, int(msg.height) or height
    intr = Intrinsics.from_matrix(k, width=cw, height=ch, distortion=d)
    return intr if (cw, ch) == (width, height) else intr.scaled(width, height)


# ---------------------------------------------------------------- sensor_msgs out (cameras, tests)
def image_message(pixels: NDArray[Any], encoding: str, *, stamp_ns: int, frame_id: str,
                  distro: Distro | str = Distro.JAZZY) -> Any:
    """A sensor_msgs/Image of ``pixels`` (what a ROS 2 camera driver publishes)."""
    arr = np.ascontiguousarray(pixels)
    h, w = arr.shape[:2]
    step = arr.nbytes // h if h else 0
    return typestore(distro).types[IMAGE](
        header=_header(stamp_ns, frame_id, distro), height=h, width=w, encoding=encoding,
        is_bigendian=0, step=step, data=np.frombuffer(arr.astype(arr.dtype.newbyteorder("<"),
                                                                 copy=False).tobytes(), np.uint8))


def camera_info_message(intr: Intrinsics, *, stamp_ns: int, frame_id: str,
                        distro: Distro | str = Distro.JAZZY) -> Any:
    """A sensor_msgs/CameraInfo of ``intr`` (plumb_bob, identity R, P = [K | 0])."""
    t = typestore(distro).types
    k = intr.matrix
    p = np.hstack([k, np.zeros((3, 1))])
    d = np.array(intr.distortion if intr.distortion else (0.0,) * 5, dtype=np.float64)
    model = "rational_polynomial" if len(d) == 8 else "plumb_bob"
    roi = t["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0,
                                                do_rectify=False)
    return t[CAMERA_INFO](header=_header(stamp_ns, frame_id, distro), height=intr.height,
                          width=intr.width, distortion_model=model, d=d, k=k.ravel(),
                          r=np.eye(3).ravel(), p=p.ravel(), binning_x=0, binning_y=0, roi=roi)


# ---------------------------------------------------------------- vision_msgs out
def _point(t: dict[str, Any], xyz: NDArray[np.float64]) -> Any:
    return t["geometry_msgs/msg/Point"](x=float(xyz[0]), y=float(xyz[1]), z=float(xyz[2]))


def _pose(t: dict[str, Any], xyz: NDArray[np.float64]) -> Any:
    qx, qy, qz, qw = _IDENTITY_QUATERNION
    return t["geometry_msgs/msg/Pose"](position=_point(t, xyz),
                                       orientation=t["geometry_msgs/msg/Quaternion"](x=qx, y=qy, z=qz, w=qw))


def _hypotheses(t: dict[str, Any], det: Detections, i: int) -> list[Any]:
    hyp = t["vision_msgs/msg/ObjectHypothesis"](class_id=det.class_names[i], score=float(det.scores[i]))
    cov = t["geometry_msgs/msg/PoseWithCovariance"](pose=_pose(t, det.centers[i]),
                                                    covariance=np.zeros(_POSE_COVARIANCE_SIZE))
    return [t["vision_msgs/msg/ObjectHypothesisWithPose"](hypothesis=hyp, pose=cov)]


def _track_id(det: Detections, i: int) -> str:
    """The tracker's id as text; empty while the track is not confirmed (id < 0)."""
    tid = int(det.track_ids[i])
    return str(tid) if tid >= 0 else ""


def detection3d_array(det: Detections, *, stamp_ns: int, frame_id: str,
                      distro: Distro | str = Distro.JAZZY) -> Any:
    """vision_msgs/Detection3DArray of ``det``: per object one hypothesis (class name, score),
    bbox centre = 3D centre and size = extents in metres (NaN where not measured), id = track
    id (empty while unconfirmed)."""
    t = typestore(distro).types
    header = _header(stamp_ns, frame_id, distro)
    out = []
    for i in range(len(det)):
        xyz = det.centers[i]
        size = det.sizes[i]
        bbox = t["vision_msgs/msg/BoundingBox3D"](
            center=_pose(t, xyz),
            size=t["geometry_msgs/msg/Vector3"](x=float(size[0]), y=float(size[1]), z=float(size[2])))
        out.append(t["vision_msgs/msg/Detection3D"](header=header, results=_hypotheses(t, det, i),
                                                    bbox=bbox, id=_track_id(det, i)))
    return t[DETECTION_3D_ARRAY](header=header, detections=out)


def detection2d_array(det: Detections, *, stamp_ns: int, frame_id: str,
                      distro: Distro | str = Distro.JAZZY) -> Any:
    """vision_msgs/Detection2DArray of ``det``: bbox centre and size in pixels, the hypothesis'
    pose = the 3D centre, id = track id."""
    t = typestore(distro).types
    header = _header(stamp_ns, frame_id, distro)
    out = []
    for i in range(len(det)):
        x, y, w, h = (float(v) for v in det.boxes[i])
        center = t["vision_msgs/msg/Pose2D"](position=t["vision_msgs/msg/Point2D"](x=x + w / 2, y=y + h / 2),
                                             theta=0.0)
        bbox = t["vision_msgs/msg/BoundingBox2D"](center=center, size_x=w, size_y=h)
        out.append(t["vision_msgs/msg/Detection2D"](header=header, results=_hypotheses(t, det, i),
                                                    bbox=bbox, id=_track_id(det, i)))
    return t[DETECTION_2D_ARRAY](header=header, detections=out)
