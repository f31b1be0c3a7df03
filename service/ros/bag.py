"""Read ROS 1 bags and ROS 2 bags (sqlite3, MCAP) as registered RGB-D :class:`Frame` objects.

Pure Python through ``rosbags`` (no ROS install).  Opening a bag (:class:`BagReader`) finds

- the color and depth image topics (``sensor_msgs/Image`` or ``CompressedImage``), by the
  encoding of their first message, preferring topic names that say ``color``/``rgb`` and
  ``depth`` (override with :class:`BagOptions` ``color_topic`` / ``depth_topic``);
- each one's ``sensor_msgs/CameraInfo``: the camera-info topic sharing the longest leading
  path with the image topic (``/cam/color/image_raw`` -> ``/cam/color/camera_info``); depth
  falls back to the color's when it is the only one;
- the depth unit of 16-bit depth (RealSense ``option/Depth Units``, else 1 mm, ROS REP 118);
- the static depth -> color transform (:mod:`service.ros.extrinsics`; identity if none);
- color/depth pairs by approximate time (:func:`service.ros.sync.pair_by_time`, ``slop_s``).

:meth:`BagReader.frames` then decodes only the paired messages, converts depth to z
(``depth_model``) and registers it to the color image (``align``), yielding frames in time order.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Iterator
from dataclasses import dataclass, field
from enum import StrEnum
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from rosbags.highlevel import AnyReader, AnyReaderError
from rosbags.interfaces import Connection
from rosbags.rosbag1 import ReaderError as Ros1ReaderError
from rosbags.rosbag2 import ReaderError as Ros2ReaderError
from rosbags.typesys import Stores, get_typestore

from segmentation.core.errors import FormatError, ValidationError
from segmentation.core.units import NS_PER_S
from segmentation.frame import ChannelOrder, Frame, Intrinsics, depth_to_metres
from segmentation.registration import (
    DepthModel,
    register_color,
    register_depth,
    to_z_depth,
    validate_transform,
)
from service.ros.extrinsics import find_depth_to_color
from service.ros.images import (
    CAMERA_INFO_TYPE,
    IMAGE_TYPE,
    IMAGE_TYPES,
    ImageKind,
    camera_info_intrinsics,
    decode,
    image_kind,
)
from service.ros.sync import Pair, header_stamp_ns, nearest_skew_ns, pair_by_time
from service.ros.topics import COLOR_HINTS, DEPTH_HINTS, by_topic, common_prefix, first_message, name_score

__all__ = ["BAG_SUFFIXES", "Align", "BagOptions", "BagReader", "BagStreams", "is_bag"]

log = logging.getLogger("rgbd_detect.recordings")

BAG_SUFFIXES = frozenset({".bag", ".mcap", ".db3"})  # ROS 1 bag, ROS 2 MCAP / sqlite3 storage files
ROS2_METADATA = "metadata.yaml"  # marks a ROS 2 bag folder
DEFAULT_SLOP_S = 0.15  # max color/depth stamp difference of a pair (RealSense bags skew ~0.1 s)
DEFAULT_DEPTH_SCALE_M = 0.001  # metres per unit of 16-bit depth (ROS REP 118: millimetres)
DEFAULT_FPS = 30.0  # rate when a bag has too few messages to measure one
BAG_SOURCE = "rosbag"  # source id of the frames
DEPTH_UNITS_SUFFIX = "/option/Depth Units/value"  # RealSense SDK std_msgs/Float32 depth unit
IDENTITY_ATOL = 1e-9  # a transform this close to I (and equal intrinsics) skips registration
TRANSFORM_SIZE = 16


class Align(StrEnum):
    """Which camera the frames are in."""

    COLOR = "color"  # depth registered to the color image (color intrinsics); the default
    DEPTH = "depth"  # color resampled into the depth image (depth intrinsics)
    NONE = "none"  # depth is already registered to color (e.g. aligned_depth_to_color topics)


def _enum(cls: type[StrEnum], value: object, name: str) -> Any:
    try:
        return cls(str(value))
    except ValueError as err:
        raise ValidationError(name, repr(value), "one of " + ", ".join(m.value for m in cls)) from err


@dataclass(frozen=True, slots=True, kw_only=True)
class BagOptions:
    """How to read a bag; every field has a working default (auto-detection)."""

    color_topic: str | None = None
    """Color image topic; None picks one by message type and encoding."""
    depth_topic: str | None = None
    """Depth image topic; None picks one by message type and encoding."""
    color_info_topic: str | None = None
    """CameraInfo of the color image; None picks the one next to the color topic."""
    depth_info_topic: str | None = None
    """CameraInfo of the depth image; None picks the one next to the depth topic."""
    slop_s: float = DEFAULT_SLOP_S
    """Largest color/depth stamp difference of a pair (seconds); ApproximateTime's slop."""
    depth_scale: float | None = None
    """Metres per unit of 16-bit depth; None: the bag's RealSense depth unit, else 0.001."""
    depth_model: DepthModel = DepthModel.Z
    """``z`` (most sensors) or ``radial`` (time-of-flight distance along the ray)."""
    align: Align = Align.COLOR
    """``color``: register depth to color; ``depth``: color to depth; ``none``: pre-registered."""
    depth_to_color: tuple[float, ...] | None = None
    """Override of the recorded 4x4 depth -> color transform (16 numbers, row-major)."""
    source: str = BAG_SOURCE
    """Source id of the frames."""

    def __post_init__(self) -> None:
        if not (isinstance(self.slop_s, (int, float)) and math.isfinite(self.slop_s) and self.slop_s >= 0):
            raise ValidationError("slop_s", repr(self.slop_s), "a finite number of seconds >= 0")
        scale = self.depth_scale
        if scale is not None and not (isinstance(scale, (int, float)) and math.isfinite(scale) and scale > 0):
            raise ValidationError("depth_scale", repr(self.depth_scale), "metres per unit > 0, or None")
        object.__setattr__(self, "depth_model", _enum(DepthModel, self.depth_model, "depth_model"))
        object.__setattr__(self, "align", _enum(Align, self.align, "align"))
        if self.depth_to_color is not None:
            m = np.asarray(self.depth_to_color, dtype=np.float64).ravel()
            if m.size != TRANSFORM_SIZE:
                raise ValidationError("depth_to_color", f"{m.size} numbers", "a 4x4 matrix (16 numbers)")
            object.__setattr__(self, "depth_to_color",
                               tuple(float(x) for x in validate_transform(m.reshape(4, 4)).ravel()))
        if not isinstance(self.source, str) or not self.source:
            raise ValidationError("source", repr(self.source), "a non-empty string")


@dataclass(frozen=True, slots=True)
class BagStreams:
    """What was found in a bag: topics, intrinsics, depth unit and depth -> color transform."""

    color_topic: str
    depth_topic: str
    color_type: str
    depth_type: str
    color_info_topic: str | None
    depth_info_topic: str | None
    color_intrinsics: Intrinsics
    depth_intrinsics: Intrinsics
    depth_scale: float
    depth_to_color: tuple[float, ...]
    extrinsic_source: str = field(default="none (identity assumed)")

    @property
    def transform(self) -> NDArray[np.float64]:
        """``depth_to_color`` as a 4x4 array."""
        return np.asarray(self.depth_to_color, dtype=np.float64).reshape(4, 4)


def is_bag(path: Path) -> bool:
    """Whether ``path`` is a ROS 1 bag file, a ROS 2 bag folder or a ROS 2 storage file."""
    return (path.is_file() and path.suffix in BAG_SUFFIXES) or \
        (path.is_dir() and (path / ROS2_METADATA).is_file())


def _open(path: Path) -> AnyReader:
    try:
        reader = AnyReader([path], default_typestore=get_typestore(Stores.LATEST))
        reader.open()
    except (AnyReaderError, Ros1ReaderError, Ros2ReaderError, OSError, ValueError, KeyError) as err:
        raise FormatError(f"rosbag {path}: cannot read ({err}); accepted: a ROS 1 .bag, a ROS 2 bag "
                          "folder (metadata.yaml) or a .mcap/.db3 file") from err
    return reader


class BagReader:
    """A bag's paired, registered frames; reading happens lazily in :meth:`frames`."""

    def __init__(self, path: Path | str, *, options: BagOptions | None = None,
                 color_intrinsics: Intrinsics | None = None) -> None:
        self.path = Path(path)
        self.options = options or BagOptions()
        self._override_intrinsics = color_intrinsics
        self._frame_ids: dict[str, str] = {}  # image topic -> header.frame_id (for tf)
        self._depth_stamps: list[int] = []
        reader = _open(self.path)
        try:
            self.streams = self._select(reader)
            self.pairs = self._pair(reader)
        finally:
            reader.close()
        self.fps = self._fps()

    @property
    def name(self) -> str:
        """The bag's file or folder name."""
        return self.path.name

    def __len__(self) -> int:
        return len(self.pairs)

    # ------------------------------------------------------------------ discovery
    def _image_topic(self, reader: AnyReader, topics: dict[str, list[Connection]], kind: ImageKind,
                     wanted: str | None) -> str:
        what = f"{kind.value}_topic"
        images = {t: cs for t, cs in topics.items() if cs[0].msgtype in IMAGE_TYPES}
        if wanted is not None:
            if wanted not in topics:
                raise FormatError(f"rosbag {self.path}: {what} {wanted!r} not in the bag; accepted: one of "
                                  f"its image topics {sorted(images) or 'none'}")
            if wanted not in images:
                raise ValidationError(f"{what} {wanted}", topics[wanted][0].msgtype,
                                      " or ".join(sorted(IMAGE_TYPES)))
            candidates = {wanted: images[wanted]}
        else:
            candidates = images
        found: list[str] = []
        kinds: dict[str, str] = {}
        for topic, conns in sorted(candidates.items()):
            msg = first_message(reader, conns)
            if msg is None:
                continue
            try:
                k = image_kind(msg, conns[0].msgtype, topic)
            except ValidationError as err:
                if wanted is not None or len(candidates) == 1:
                    raise
                kinds[topic] = f"unsupported {err.got}"
                continue
            kinds[topic] = k.value
            if k is kind:
                found.append(topic)
                self._frame_ids[topic] = str(msg.header.frame_id)
        if not found:
            if wanted is not None:
                raise ValidationError(f"{what} {wanted}", f"{kinds.get(wanted, 'no messages')} images",
                                      f"a {kind.value} image topic")
            raise FormatError(f"rosbag {self.path}: no {kind.value} image topic (found "
                              f"{kinds or 'no images'}); accepted: sensor_msgs/Image or CompressedImage "
                              f"with a {kind.value} encoding")
        hints = COLOR_HINTS if kind is ImageKind.COLOR else DEPTH_HINTS
        return max(found, key=lambda t: (*name_score(t, hints), topics[t][0].msgtype == IMAGE_TYPE,
                                          sum(c.msgcount for c in topics[t]), t))

    def _info_topic(self, topics: dict[str, list[Connection]], image: str, wanted: str | None,
                    exclude: str | None, what: str) -> str | None:
        infos = sorted(t for t, cs in topics.items() if cs[0].msgtype == CAMERA_INFO_TYPE)
        if wanted is not None:
            if wanted not in infos:
                raise FormatError(f"rosbag {self.path}: {what} {wanted!r} is not a sensor_msgs/CameraInfo "
                                  f"topic; accepted: one of {infos or 'none (the bag has no CameraInfo)'}")
            return wanted
        choices = [t for t in infos if t != exclude] or infos
        if not choices:
            return None
        return max(choices, key=lambda t: (common_prefix(t, image), t))

    def _intrinsics(self, reader: AnyReader, topics: dict[str, list[Connection]], topic: str | None,
                    image: str) -> Intrinsics | None:
        if topic is None:
            return None
        msg = first_message(reader, topics[topic])
        if msg is None:
            raise FormatError(f"rosbag {self.path}: {topic} (CameraInfo of {image}) has no messages")
        if not self._frame_ids.get(image):
            self._frame_ids[image] = str(msg.header.frame_id)
        return camera_info_intrinsics(msg, topic)

    def _depth_scale(self, reader: AnyReader, topics: dict[str, list[Connection]], depth_topic: str) -> float:
        if self.options.depth_scale is not None:
            return float(self.options.depth_scale)
        for topic, conns in sorted(topics.items()):
            prefix = topic[: -len(DEPTH_UNITS_SUFFIX)]
            if topic.endswith(DEPTH_UNITS_SUFFIX) and depth_topic.startswith(prefix + "/"):
                msg = first_message(reader, conns)
                value = float(getattr(msg, "data", 0.0)) if msg is not None else 0.0
                if math.isfinite(value) and value > 0:
                    return value
        return DEFAULT_DEPTH_SCALE_M

    def _select(self, reader: AnyReader) -> BagStreams:
        o = self.options
        topics = by_topic(reader)
        if not topics or reader.message_count == 0:
            raise FormatError(f"rosbag {self.path}: empty (no messages); accepted: a bag with color and "
                              "depth sensor_msgs/Image (or CompressedImage) topics and their CameraInfo")
        color = self._image_topic(reader, topics, ImageKind.COLOR, o.color_topic)
        depth = self._image_topic(reader, topics, ImageKind.DEPTH, o.depth_topic)
        c_info = self._info_topic(topics, color, o.color_info_topic, None, "color_info_topic")
        d_info = self._info_topic(topics, depth, o.depth_info_topic, c_info, "depth_info_topic")
        c_intr = self._override_intrinsics or self._intrinsics(reader, topics, c_info, color)
        d_intr = self._intrinsics(reader, topics, d_info, depth) or c_intr
        if c_intr is None or d_intr is None:
            raise FormatError(f"rosbag {self.path}: no sensor_msgs/CameraInfo for {color} (topics: "
                              f"{sorted(topics)}); accepted: a CameraInfo topic next to the image, "
                              "color_info_topic=..., or explicit intrinsics")
        if o.depth_to_color is not None:
            t, src = np.asarray(o.depth_to_color).reshape(4, 4), "option depth_to_color"
        elif (found := find_depth_to_color(reader, color_topic=color, depth_topic=depth,
                                           color_frame=self._frame_ids.get(color, ""),
                                           depth_frame=self._frame_ids.get(depth, ""))) is not None:
            t, src = found
        else:
            t, src = np.eye(4), "none (identity assumed)"
            if o.align is not Align.NONE and d_intr != c_intr:
                log.warning("rosbag %s: no depth -> color transform found; assuming identity", self.path)
        return BagStreams(color, depth, topics[color][0].msgtype, topics[depth][0].msgtype, c_info, d_info,
                          c_intr, d_intr, self._depth_scale(reader, topics, depth),
                          tuple(float(x) for x in t.ravel()), src)

    def _pair(self, reader: AnyReader) -> tuple[Pair, ...]:
        s = self.streams
        stamps: dict[str, list[int]] = {s.color_topic: [], s.depth_topic: []}
        conns = [c for c in reader.connections if c.topic in stamps]
        for conn, t, raw in reader.messages(connections=conns):
            stamps[conn.topic].append(header_stamp_ns(raw, ros2=reader.is2, fallback_ns=t))
        self._depth_stamps = stamps[s.depth_topic]
        cs, ds = stamps[s.color_topic], stamps[s.depth_topic]
        pairs = pair_by_time(cs, ds, slop_ns=round(self.options.slop_s * NS_PER_S))
        if not pairs:
            skew = nearest_skew_ns(cs, ds)
            got = "no messages" if skew is None else f"nearest {skew / 1e6:.1f} ms apart"
            raise FormatError(f"rosbag {self.path}: no {s.color_topic} / {s.depth_topic} pair within slop_s="
                              f"{self.options.slop_s} s ({len(cs)} color, {len(ds)} depth messages, {got}); "
                              "accepted: raise slop_s")
        return tuple(pairs)

    def _fps(self) -> float:
        for stamps in ([p.color_ns for p in self.pairs], sorted(self._depth_stamps)):
            span = (stamps[-1] - stamps[0]) / NS_PER_S if len(stamps) > 1 else 0.0
            if span > 0:
                return (len(stamps) - 1) / span
        return DEFAULT_FPS

    # ------------------------------------------------------------------ frames
    def _frame(self, reader: AnyReader, color_raw: bytes, depth_raw: bytes, pair: Pair, index: int) -> Frame:
        s, o = self.streams, self.options
        color, ck = decode(reader.deserialize(color_raw, s.color_type), s.color_type, s.color_topic)
        raw, dk = decode(reader.deserialize(depth_raw, s.depth_type), s.depth_type, s.depth_topic)
        if ck is not ImageKind.COLOR or dk is not ImageKind.DEPTH:
            raise ValidationError(f"{s.color_topic} / {s.depth_topic}", f"{ck.value} / {dk.value} images",
                                  "color / depth images (the encoding changed mid-bag)")
        d_intr = s.color_intrinsics if o.align is Align.NONE else s.depth_intrinsics
        for topic, img, intr in ((s.color_topic, color, s.color_intrinsics), (s.depth_topic, raw, d_intr)):
            if img.shape[:2] != (intr.height, intr.width):
                raise ValidationError(f"{topic} image", f"{img.shape[1]}x{img.shape[0]}",
                                      f"the CameraInfo size {intr.width}x{intr.height}")
        scale = 1.0 if raw.dtype.kind == "f" else s.depth_scale
        depth = to_z_depth(depth_to_metres(raw, scale), d_intr, o.depth_model)
        t = s.transform
        same = d_intr == s.color_intrinsics and np.allclose(t, np.eye(4), atol=IDENTITY_ATOL)
        intr = s.color_intrinsics
        if o.align is Align.COLOR and not same:
            depth = register_depth(depth, depth_intrinsics=d_intr, color_intrinsics=intr, depth_to_color=t)
        elif o.align is Align.DEPTH and not same:
            color, _ = register_color(color, depth, depth_intrinsics=d_intr, color_intrinsics=intr,
                                      depth_to_color=t)
            intr = d_intr
        return Frame(color, depth, intr, ChannelOrder.BGR, pair.color_ns, index, o.source)

    def frames(self) -> Iterator[Frame]:
        """The paired frames in time order (the bag is re-read; only paired messages are decoded)."""
        s = self.streams
        want = {s.color_topic: {p.color: k for k, p in enumerate(self.pairs)},
                s.depth_topic: {p.depth: k for k, p in enumerate(self.pairs)}}
        reader = _open(self.path)
        try:
            counts = dict.fromkeys(want, 0)
            got: dict[int, dict[str, bytes]] = {}
            next_k = 0
            conns = [c for c in reader.connections if c.topic in want]
            for conn, _t, raw in reader.messages(connections=conns):
                i = counts[conn.topic]
                counts[conn.topic] = i + 1
                k = want[conn.topic].get(i)
                if k is None:
                    continue
                got.setdefault(k, {})[conn.topic] = bytes(raw)
                while len(got.get(next_k, {})) == 2:
                    entry = got.pop(next_k)
                    yield self._frame(reader, entry[s.color_topic], entry[s.depth_topic], self.pairs[next_k],
                                      next_k)
                    next_k += 1
        finally:
            reader.close()
