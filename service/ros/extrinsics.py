"""Find the static depth -> color transform recorded in a bag.

Looked for, in this order (the first found wins):

1. RealSense SDK layout (``rs-record``, ``realsense-viewer``): every stream has a
   ``<stream prefix>/tf/<reference stream>`` ``geometry_msgs/Transform`` holding the extrinsic
   from the reference stream to that stream (``p_stream = R p_ref + t``); the depth stream is
   usually the reference (identity).  ``T_color_depth = T_color_ref @ inv(T_depth_ref)``.
2. ``realsense2_camera``'s ``extrinsics/depth_to_color`` topic (``Extrinsics``: column-major
   ``rotation[9]``, ``translation[3]``, depth to color).
3. ``/tf_static`` and ``/tf`` (``tf2_msgs/TFMessage``): the chain between the depth and color
   images' ``header.frame_id`` through the transform tree (the first value of each edge).

A transform maps depth-camera points into the color camera: ``p_color = T @ p_depth``.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Iterator
from typing import Any

import numpy as np
from numpy.typing import NDArray
from rosbags.highlevel import AnyReader
from rosbags.interfaces import Connection

from segmentation.registration import transform_from_quaternion, validate_transform
from service.ros.topics import first_message

__all__ = ["find_depth_to_color", "stream_prefix"]

Transform = NDArray[np.float64]

TRANSFORM_TYPE = "geometry_msgs/msg/Transform"
TF_TYPE = "tf2_msgs/msg/TFMessage"
TF_TOPICS = ("/tf_static", "/tf")  # static first: its edges win over /tf's
EXTRINSICS_TYPE_SUFFIX = "/msg/Extrinsics"  # realsense2_camera/msg/Extrinsics (and realsense_ros_camera)
DEPTH_TO_COLOR_HINT = "depth_to_color"
IMAGE_DATA_SUFFIX = "/image/data"  # RealSense SDK image topic: <stream prefix>/image/data
MAX_TF_MESSAGES = 500  # /tf is read this far at most (a static camera edge appears early)
ROTATION_SIZE, TRANSLATION_SIZE = 9, 3


def stream_prefix(image_topic: str) -> str | None:
    """The RealSense SDK stream prefix of an image topic (``/device_0/sensor_1/Color_0``)."""
    return image_topic[: -len(IMAGE_DATA_SUFFIX)] if image_topic.endswith(IMAGE_DATA_SUFFIX) else None


def _messages(reader: AnyReader, conns: list[Connection], limit: int | None = None) -> Iterator[Any]:
    gen = reader.messages(connections=conns)
    try:
        for n, (conn, _t, raw) in enumerate(gen):
            if limit is not None and n >= limit:
                return
            yield reader.deserialize(raw, conn.msgtype)
    finally:
        gen.close()


def _tf_matrix(msg: Any) -> Transform:
    t, q = msg.translation, msg.rotation
    return transform_from_quaternion((float(t.x), float(t.y), float(t.z)),
                                     (float(q.x), float(q.y), float(q.z), float(q.w)))


def _realsense(reader: AnyReader, color_topic: str, depth_topic: str) -> Transform | None:
    cp, dp = stream_prefix(color_topic), stream_prefix(depth_topic)
    if cp is None or dp is None:
        return None
    found: dict[tuple[str, str], list[Connection]] = {}
    for c in reader.connections:
        if c.msgtype != TRANSFORM_TYPE:
            continue
        for kind, prefix in (("color", cp), ("depth", dp)):
            if c.topic.startswith(prefix + "/tf/"):
                found.setdefault((kind, c.topic.rsplit("/", 1)[1]), []).append(c)
    for (kind, ref), conns in sorted(found.items()):
        if kind != "color" or ("depth", ref) not in found:
            continue
        c_msg, d_msg = first_message(reader, conns), first_message(reader, found[("depth", ref)])
        if c_msg is not None and d_msg is not None:
            return np.asarray(_tf_matrix(c_msg) @ np.linalg.inv(_tf_matrix(d_msg)), dtype=np.float64)
    return None


def _realsense_ros(reader: AnyReader) -> Transform | None:
    conns = [c for c in reader.connections
             if c.msgtype.endswith(EXTRINSICS_TYPE_SUFFIX) and DEPTH_TO_COLOR_HINT in c.topic]
    msg = first_message(reader, conns) if conns else None
    if msg is None:
        return None
    r = np.asarray(msg.rotation, dtype=np.float64).ravel()
    t = np.asarray(msg.translation, dtype=np.float64).ravel()
    if r.size != ROTATION_SIZE or t.size != TRANSLATION_SIZE:
        return None
    m = np.eye(4)
    m[:3, :3] = r.reshape(3, 3).T  # column-major
    m[:3, 3] = t
    return validate_transform(m, field="extrinsics/depth_to_color")


def _strip(frame: str) -> str:
    return frame.lstrip("/")


def _tf_edges(reader: AnyReader) -> dict[tuple[str, str], Transform]:
    """(parent, child) -> T_parent_child, static edges first, then the first /tf value."""
    edges: dict[tuple[str, str], Transform] = {}
    for topic in TF_TOPICS:
        conns = [c for c in reader.connections if c.topic == topic and c.msgtype == TF_TYPE]
        if not conns:
            continue
        for msg in _messages(reader, conns, None if topic == TF_TOPICS[0] else MAX_TF_MESSAGES):
            for ts in msg.transforms:
                key = (_strip(str(ts.header.frame_id)), _strip(str(ts.child_frame_id)))
                if key not in edges:
                    edges[key] = _tf_matrix(ts.transform)
    return edges


def _chain(edges: dict[tuple[str, str], Transform], depth_frame: str, color_frame: str) -> Transform | None:
    """T_color_depth through the tree, by breadth-first search from the depth frame."""
    links: dict[str, list[tuple[str, Transform]]] = {}
    for (parent, child), m in edges.items():
        links.setdefault(child, []).append((parent, m))  # p_parent = m p_child
        links.setdefault(parent, []).append((child, np.asarray(np.linalg.inv(m), dtype=np.float64)))
    seen: dict[str, Transform] = {depth_frame: np.eye(4)}  # frame f -> T_f_depth
    queue = deque([depth_frame])
    while queue:
        f = queue.popleft()
        if f == color_frame:
            return seen[f]
        for g, m in links.get(f, []):
            if g not in seen:
                seen[g] = m @ seen[f]
                queue.append(g)
    return None


def find_depth_to_color(reader: AnyReader, *, color_topic: str, depth_topic: str, color_frame: str,
                        depth_frame: str) -> tuple[Transform, str] | None:
    """The recorded ``T_color_depth`` and where it came from, or None if the bag has none."""
    if (m := _realsense(reader, color_topic, depth_topic)) is not None:
        return validate_transform(m), f"RealSense extrinsics ({stream_prefix(color_topic)}/tf)"
    if (m := _realsense_ros(reader)) is not None:
        return m, "realsense2_camera extrinsics/depth_to_color"
    cf, df = _strip(color_frame), _strip(depth_frame)
    if cf and df:
        if cf == df:
            return np.eye(4), f"same frame_id {cf!r}"
        edges = _tf_edges(reader)
        if (m := _chain(edges, df, cf)) is not None:
            return validate_transform(m), f"tf {df} -> {cf}"
    return None
