"""An Intel RealSense camera, or an SDK-recorded ``.bag``, as a :class:`FrameSource`.

The only module that imports Intel's SDK (``pyrealsense2``, the ``realsense`` extra), and only
when a camera is opened.  A live camera and a playback run one code path: ``rs.pipeline``
started on the device (or with ``config.enable_device_from_file``, the playback not in real
time so no frame is dropped), ``rs.align(rs.stream.color)`` registering depth to color, the
color stream profile's intrinsics, the depth sensor's depth scale, and each frame stamped with
the color frame's device timestamp (``frame.get_timestamp()``, in its ``timestamp_domain``)
and numbered with its device frame number.

Specs (:func:`parse_spec`): ``realsense`` (the first camera connected), ``realsense:SERIAL``
(a camera by serial number) and ``realsense:FILE.bag`` (a file the SDK recorded, played
through the SDK).  A plain ``FILE.bag`` path is a ROS bag, read and registered by
:mod:`service.ros` without the SDK.  See docs/camera.md.
"""

from __future__ import annotations

import logging
import platform
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from segmentation.frame import ChannelOrder, Frame, Intrinsics, depth_to_metres
from service.camera import CameraError
from service.sources import check_source

__all__ = ["CAMERA_FRAMES", "INSTALL_HINT", "SPEC", "WHEEL_PLATFORMS", "RealsenseCamera",
           "RealsenseOptions", "StreamInfo", "has_wheel", "parse_spec", "sdk"]

log = logging.getLogger("rgbd_detect.camera")

SPEC = "realsense"
"""The recording spec's kind: ``realsense``, ``realsense:SERIAL`` or ``realsense:FILE.bag``."""
INSTALL_HINT = ("pip install 'rgbd-detect[realsense]' and the libusb-1.0-0 package "
                "(Debian/Ubuntu: apt install libusb-1.0-0)")
WHEEL_PLATFORMS = frozenset({("linux", "x86_64"), ("win32", "AMD64")})
"""(sys.platform, machine) pairs Intel publishes pyrealsense2 wheels for (pyproject's marker on
the extra says the same); elsewhere librealsense is built from source with its Python bindings."""
DEFAULT_WIDTH = 640
"""Image width asked of a live camera: wider sees finer detail and costs more time per frame."""
DEFAULT_HEIGHT = 480
"""Image height asked of a live camera (with :data:`DEFAULT_WIDTH`, a size every D400 streams)."""
DEFAULT_FPS = 30
"""Frames per second asked of a live camera: more follows motion better, and the service drops
what it cannot keep up with; the D400 family streams 6, 15, 30 or 60."""
DEFAULT_SOURCE = "realsense"
"""Source id of the published frames unless told (``rgbd/realsense/frame``)."""
CAMERA_FRAMES = 300
"""Frames a live camera gives ``predict`` / ``detect`` / ``dataset capture`` unless told (10 s
at 30 fps): more records longer; a playback always stops at the file's end."""
FRAME_TIMEOUT_S = 5.0
"""Longest wait for the camera's next frames before failing: longer tolerates a slow USB
start, shorter reports an unplugged camera sooner."""
PLAYBACK_ATTEMPTS = 3
"""Playbacks of a file started before one gives a frameset: the SDK starts a playback in real
time before it can be slowed, so on a busy machine a short file can run out unread."""
PLAYBACK_POLL_S = 0.1
"""How often a playback is checked for its end while waiting: shorter ends sooner, wakes more."""
_COLOR_FORMATS = {"rgb8": ChannelOrder.RGB, "bgr8": ChannelOrder.BGR,
                  "rgba8": ChannelOrder.RGB, "bgra8": ChannelOrder.BGR}  # alpha is dropped
_OPENCV_MODELS = {"brown_conrady"}  # RealSense distortion models whose coefficients are OpenCV's


def has_wheel() -> bool:
    """Whether this platform is one :data:`WHEEL_PLATFORMS` holds (pip can install the SDK)."""
    return (sys.platform, platform.machine()) in WHEEL_PLATFORMS



class _EmptyPlaybackError(CameraError):
    """A playback that ended before giving a frameset with depth and color (tried again)."""


def sdk() -> Any:
    """The ``pyrealsense2`` module; :class:`CameraError` saying what to install without it."""
    try:
        import pyrealsense2
    except ImportError as err:
        if "libusb" in str(err):
            why, fix = "its libusb-1.0 library is missing", INSTALL_HINT
        elif has_wheel():
            why, fix = "it is not installed", INSTALL_HINT
        else:
            why = f"Intel publishes no wheel for {sys.platform} {platform.machine()}"
            fix = "build librealsense with its Python bindings (BUILD_PYTHON_BINDINGS=ON)"
        raise CameraError(f"the RealSense SDK (pyrealsense2) cannot be imported: {why}; "
                          f"install: {fix}") from err
    return pyrealsense2


def _positive(name: str, value: int) -> None:
    if isinstance(value, bool) or not isinstance(value, int) or value <= 0:
        raise CameraError(f"{name}: got {value!r}; accepted: an integer > 0")


@dataclass(frozen=True, slots=True, kw_only=True)
class RealsenseOptions:
    """Which camera (``serial``, else the first connected) or file (``playback``), the stream
    asked of a live camera, how many frames (0: until stopped, or the file's end), and the
    source id of the frames."""

    serial: str | None = None
    playback: Path | None = None
    width: int = DEFAULT_WIDTH
    height: int = DEFAULT_HEIGHT
    fps: int = DEFAULT_FPS
    frames: int = 0
    source: str = DEFAULT_SOURCE

    def __post_init__(self) -> None:
        if self.serial is not None and self.playback is not None:
            raise CameraError(f"serial {self.serial!r} and playback {self.playback}: accepted: "
                              "one of them (a live camera or a recording)")
        if self.serial is not None and not (self.serial.isascii() and self.serial.isalnum()):
            raise CameraError(f"serial: got {self.serial!r}; accepted: the camera's serial "
                              "number (letters and digits, as `rs-enumerate-devices` shows)")
        if self.playback is not None and self.playback.suffix.lower() != ".bag":
            raise CameraError(f"playback: got {self.playback}; accepted: a .bag file recorded "
                              "by the RealSense SDK (realsense-viewer, rs-record)")
        for name in ("width", "height", "fps"):
            _positive(name, getattr(self, name))
        if isinstance(self.frames, bool) or not isinstance(self.frames, int) or self.frames < 0:
            raise CameraError(f"frames: got {self.frames!r}; accepted: an integer >= 0 "
                              "(0 = until stopped or the file's end)")
        check_source(self.source)


def parse_spec(spec: str, *, frames: int | None = None) -> RealsenseOptions | None:
    """The options of ``realsense``, ``realsense:SERIAL`` or ``realsense:FILE.bag`` (None for
    any other spec).  ``frames`` bounds the frames (default: :data:`CAMERA_FRAMES` from a
    live camera, the whole of a file)."""
    if spec != SPEC and not spec.startswith(SPEC + ":"):
        return None
    rest = spec[len(SPEC) + 1:]
    if spec.endswith(":") and not rest:
        raise CameraError(f"recording {spec!r}: accepted: realsense, realsense:SERIAL or "
                          "realsense:FILE.bag")
    playback = Path(rest) if rest.lower().endswith(".bag") or "/" in rest else None
    serial = rest if rest and playback is None else None
    if frames is None:
        frames = 0 if playback is not None else CAMERA_FRAMES
    return RealsenseOptions(serial=serial, playback=playback, frames=frames)


@dataclass(slots=True)
class StreamInfo:
    """What the device said when its stream started (mutable: filled then, and counted on)."""

    device: str = ""
    serial: str = ""
    depth_scale: float = 0.0
    intrinsics: Intrinsics | None = None
    timestamp_domain: str = ""
    framesets: int = 0
    incomplete: int = 0  # framesets without both depth and color after alignment, skipped


def intrinsics_of(intr: Any) -> Intrinsics:
    """Our :class:`Intrinsics` of an ``rs.intrinsics``: OpenCV-ordered distortion kept for the
    Brown-Conrady model, all-zero coefficients dropped; other models' coefficients dropped with
    a warning (they are not OpenCV's)."""
    coeffs = tuple(float(c) for c in intr.coeffs)
    model = intr.model.name
    if any(coeffs) and model not in _OPENCV_MODELS:
        log.warning("RealSense distortion model %s is not OpenCV's; its coefficients are "
                    "ignored", model)
    keep = coeffs if any(coeffs) and model in _OPENCV_MODELS else ()
    return Intrinsics(float(intr.fx), float(intr.fy), float(intr.ppx), float(intr.ppy),
                      int(intr.width), int(intr.height), keep)


def registered_frame(color: Any, depth: Any, *, intrinsics: Intrinsics, depth_scale: float,
                     source: str) -> Frame:
    """A :class:`Frame` of an aligned color and depth frame pair: the color frame's device
    timestamp (ms to ns) and frame number, depth in metres by ``depth_scale``."""
    fmt = color.get_profile().format().name
    order = _COLOR_FORMATS.get(fmt)
    if order is None:
        raise CameraError(f"color format: got {fmt}; accepted: one of {', '.join(_COLOR_FORMATS)}")
    pixels = np.array(np.asanyarray(color.get_data())[:, :, :3])  # a copy the SDK cannot reuse
    raw = np.asanyarray(depth.get_data())
    return Frame(pixels, depth_to_metres(raw, depth_scale), intrinsics, order,
                 max(0, round(color.get_timestamp() * 1e6)), int(color.get_frame_number()),
                 source)


@dataclass(frozen=True, slots=True)
class _FileInfo:
    fps: float
    duration_s: float


@dataclass(frozen=True, slots=True, kw_only=True)
class RealsenseCamera:
    """A RealSense camera or SDK-recorded ``.bag`` (``options``): registered frames with the
    device's intrinsics, depth scale and timestamps.  Opening checks the camera is connected
    or the file holds depth and color; :meth:`frames` starts the stream (``info`` then says
    what the device reported)."""

    options: RealsenseOptions = field(default_factory=RealsenseOptions)
    info: StreamInfo = field(default_factory=StreamInfo, compare=False)
    _file: _FileInfo | None = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        rs = sdk()
        file = _probe_file(rs, self.options.playback) if self.options.playback else None
        if file is None:
            _check_connected(rs, self.options.serial)
        object.__setattr__(self, "_file", file)

    @property
    def name(self) -> str:
        if self.options.playback is not None:
            return self.options.playback.name
        return f"RealSense {self.options.serial or 'camera'}"

    @property
    def fps(self) -> float:
        return self._file.fps if self._file is not None else float(self.options.fps)

    def __len__(self) -> int:
        """The frame bound; for a playback without one, estimated from the file's duration (for
        a progress bar); 0 for a live camera without one (until stopped)."""
        if self._file is None:
            return self.options.frames
        estimate = max(1, round(self._file.duration_s * self._file.fps))
        return min(estimate, self.options.frames) if self.options.frames else estimate

    def frames(self, *, source: str | None = None) -> Iterator[Frame]:
        if source is not None:
            check_source(source)
        return self._frames(source or self.options.source)

    def _frames(self, source: str) -> Iterator[Frame]:
        rs = sdk()
        for attempt in range(1, PLAYBACK_ATTEMPTS + 1):
            pipe = rs.pipeline()
            try:
                profile = pipe.start(self._config(rs))
            except RuntimeError as err:
                raise CameraError(f"{self.name}: the RealSense SDK could not start it ({err}); "
                                  f"accepted: {self._accepted()}") from err
            try:
                yield from self._read(rs, pipe, profile, source)
                return
            except _EmptyPlaybackError:
                if attempt == PLAYBACK_ATTEMPTS:
                    raise
            finally:
                pipe.stop()

    def _read(self, rs: Any, pipe: Any, profile: Any, source: str) -> Iterator[Frame]:
        device = profile.get_device()
        playback = device.as_playback() if self._file is not None else None
        if playback is not None:
            playback.set_real_time(False)  # every frame, as fast as they are taken
        else:
            _global_time(rs, device)
        info, sent = self.info, 0
        info.device = device.get_info(rs.camera_info.name)
        if device.supports(rs.camera_info.serial_number):
            info.serial = device.get_info(rs.camera_info.serial_number)
        info.depth_scale = float(device.first_depth_sensor().get_depth_scale())
        color_profile = profile.get_stream(rs.stream.color).as_video_stream_profile()
        info.intrinsics = intrinsics_of(color_profile.get_intrinsics())
        align = rs.align(rs.stream.color)
        while not self.options.frames or sent < self.options.frames:
            frameset = self._next(rs, pipe, playback, sent)
            if frameset is None:
                break
            info.framesets += 1
            aligned = align.process(frameset)
            color, depth = aligned.get_color_frame(), aligned.get_depth_frame()
            if not color or not depth:
                info.incomplete += 1
                continue
            info.timestamp_domain = color.get_frame_timestamp_domain().name
            yield registered_frame(color, depth, intrinsics=info.intrinsics,
                                   depth_scale=info.depth_scale, source=source)
            sent += 1
        if playback is not None and sent == 0:
            raise _EmptyPlaybackError(f"{self.name}: the playback ended without a frameset holding "
                                 f"both depth and color ({info.framesets} framesets, "
                                 f"{PLAYBACK_ATTEMPTS} attempts)")

    def _next(self, rs: Any, pipe: Any, playback: Any, sent: int) -> Any:
        """The next frameset; None at a playback's end; CameraError after FRAME_TIMEOUT_S."""
        wait_s = PLAYBACK_POLL_S if playback is not None else FRAME_TIMEOUT_S
        deadline = time.monotonic() + FRAME_TIMEOUT_S
        while True:
            ok, frameset = pipe.try_wait_for_frames(round(wait_s * 1000))
            if ok:
                return frameset
            late = time.monotonic() >= deadline
            # a playback reads "stopped" for a moment before its first frame too
            if playback is not None and playback.current_status() == rs.playback_status.stopped \
                    and (sent or late):
                return None
            if late:
                raise CameraError(f"{self.name}: no frames within {FRAME_TIMEOUT_S:g} s "
                                  "(unplugged, or on a USB 2 port?)")

    def _config(self, rs: Any) -> Any:
        o, cfg = self.options, rs.config()
        if o.playback is not None:
            cfg.enable_device_from_file(str(o.playback), repeat_playback=False)
            return cfg
        if o.serial:
            cfg.enable_device(o.serial)
        cfg.enable_stream(rs.stream.depth, o.width, o.height, rs.format.z16, o.fps)
        cfg.enable_stream(rs.stream.color, o.width, o.height, rs.format.bgr8, o.fps)
        return cfg

    def _accepted(self) -> str:
        if self.options.playback is not None:
            return "a .bag recorded by the RealSense SDK with depth and color streams"
        o = self.options
        return (f"a width, height and fps the camera streams for both depth and color (asked "
                f"{o.width}x{o.height} at {o.fps} fps; D400: 640x480 at 6, 15, 30 or 60)")


def _global_time(rs: Any, device: Any) -> None:
    """Stamp a live camera's frames in the ``global_time`` domain: the device clock, converted
    to the host's (Unix epoch) clock, as the wire's ``stamp_ns`` wants; off by default on some
    models, set after the pipeline starts (librealsense issue 7614)."""
    for sensor in device.query_sensors():
        if sensor.supports(rs.option.global_time_enabled):
            sensor.set_option(rs.option.global_time_enabled, 1.0)


def _probe_file(rs: Any, path: Path) -> _FileInfo:
    """The color stream's rate and the duration of an SDK-recorded file; CameraError naming
    what is wrong with it."""
    if not path.is_file():
        raise CameraError(f"playback: {path} not found; accepted: a .bag file recorded by the "
                          "RealSense SDK")
    ctx = rs.context()
    try:
        device = ctx.load_device(str(path))
    except RuntimeError as err:
        raise CameraError(f"playback {path}: the RealSense SDK cannot read it ({err}); accepted: "
                          "a .bag recorded by the SDK (realsense-viewer, rs-record), not another "
                          "ROS bag (give that as FILE.bag, without realsense:)") from err
    try:
        profiles = {p.stream_type(): p for s in device.query_sensors()
                    for p in s.get_stream_profiles()}
        duration = device.as_playback().get_duration().total_seconds()
    finally:
        ctx.unload_device(str(path))
    missing = [s.name for s in (rs.stream.depth, rs.stream.color) if s not in profiles]
    if missing:
        raise CameraError(f"playback {path}: streams {', '.join(p.name for p in profiles)}; "
                          f"accepted: a recording with depth and color (missing {', '.join(missing)})")
    return _FileInfo(float(profiles[rs.stream.color].fps()), float(duration))


def _check_connected(rs: Any, serial: str | None) -> None:
    """CameraError unless a camera (with ``serial``, if given) is connected."""
    found = [d.get_info(rs.camera_info.serial_number) for d in rs.context().query_devices()]
    if not found:
        raise CameraError("realsense: no RealSense camera connected (the SDK found none); "
                          "accepted: a camera on USB 3, or a recording as realsense:FILE.bag")
    if serial is not None and serial not in found:
        raise CameraError(f"serial: got {serial}; accepted: a connected camera's serial "
                          f"({', '.join(found)})")
