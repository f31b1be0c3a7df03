"""Open a recording of any supported kind as a sequence of frames with its own rate.

Kinds: our recording folder (``meta.json``), a TUM RGB-D folder (``rgb.txt`` and
``depth.txt`` associated by nearest timestamp), a single-frame folder (color.png +
depth.png + intrinsics.json), a ROS bag (ROS 1 ``.bag``, a ROS 2 bag folder with
``metadata.yaml``, or a ROS 2 ``.mcap``/``.db3`` file; depth registered to color, see
:mod:`service.ros`), ``synthetic[:SEED[:FRAMES]]`` (a generated sequence), and
``realsense[:SERIAL|:FILE.bag]`` (an Intel RealSense camera, or a file its SDK recorded, read
through the SDK: :mod:`service.camera.realsense`).

Each kind is one small class behind the :class:`FrameSource` protocol (name, fps, length,
frames); :func:`open_recording` recognises the spec and picks the class.  A new kind is one more
class and one more line there.  ``depth_model="radial"`` converts every kind's depth from
distance-along-the-ray (time-of-flight) to z-depth.  See docs/recordings.md.
"""

from __future__ import annotations

import bisect
from collections.abc import Iterator
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Protocol, runtime_checkable

from segmentation.core.errors import FormatError, ValidationError
from segmentation.folder_recording import RecordingReader, is_recording, load_frame_dir
from segmentation.frame import Frame, Intrinsics
from segmentation.loaders import load_frame
from segmentation.registration import DepthModel, to_z_depth

if TYPE_CHECKING:
    from service.ros.bag import BagOptions, BagReader

__all__ = ["BagRecording", "FolderRecording", "FrameFolder", "FrameSource", "SyntheticRecording",
           "TumFolder", "open_recording"]

#: TUM freiburg1 defaults (the benchmark's published calibration); override with --intrinsics
TUM_DEFAULT = (517.3, 516.5, 318.6, 255.3)
TUM_MAX_DT_S = 0.02  # color and depth stamps further apart than this are not paired
TUM_DEPTH_UNIT = "tum"  # how a TUM folder's depth images are read: value / 5000 m
SYNTHETIC_FRAMES = 150  # frames of a generated sequence when not given (10 s at 15 fps)
SYNTHETIC_FPS = 15.0


@runtime_checkable
class FrameSource(Protocol):
    """Frames (loaded lazily by :meth:`frames`) with the recording's rate: one class per kind.

    A new kind (a live camera, a capture) is one more class with these members, and a line in
    :func:`open_recording` that recognises its spec.
    """

    @property
    def name(self) -> str:
        """What the CLI shows: a file or folder name."""
        ...

    @property
    def fps(self) -> float:
        """Frames per second the recording was made at (replay publishes at this rate)."""
        ...

    def __len__(self) -> int:
        """The number of frames :meth:`frames` yields."""
        ...

    def frames(self, *, source: str | None = None) -> Iterator[Frame]:
        """The frames in order (with ``source`` as their source id if given), depth as z."""
        ...


def _as_asked(frames: Iterator[Frame], *, source: str | None, radial: bool) -> Iterator[Frame]:
    """``frames`` with ``source`` as their source id if given, radial depth converted to z."""
    for f in frames:
        if source is None and not radial:
            yield f
            continue
        depth = to_z_depth(f.depth, f.intrinsics, DepthModel.RADIAL) if radial else f.depth
        yield Frame(f.color, depth, f.intrinsics, f.channel_order, f.timestamp_ns, f.sequence,
                    source or f.source, f.pose)


def _set(obj: object, **values: object) -> None:
    """Fill a frozen dataclass's derived (``init=False``) fields in ``__post_init__``."""
    for key, value in values.items():
        object.__setattr__(obj, key, value)


class _Reader(Protocol):
    @property
    def fps(self) -> float: ...

    def __len__(self) -> int: ...


class _ReaderBacked:
    """A kind read by a reader opened at construction: the path's name, the reader's rate
    and length."""

    __slots__ = ()
    path: Path
    _reader: _Reader

    @property
    def name(self) -> str:
        return self.path.name

    @property
    def fps(self) -> float:
        return self._reader.fps

    def __len__(self) -> int:
        return len(self._reader)


@dataclass(frozen=True, slots=True, kw_only=True)
class FolderRecording(_ReaderBacked):
    """Our recording folder (``meta.json``, written by ``demo`` / ``write_recording``)."""

    path: Path
    depth_model: DepthModel = DepthModel.Z
    _reader: RecordingReader = field(init=False, repr=False, compare=False)

    @staticmethod
    def accepts(path: Path) -> bool:
        return is_recording(path)

    def __post_init__(self) -> None:
        _set(self, _reader=RecordingReader(self.path))

    @property
    def depth_unit(self) -> str:
        """How the stored depth images encode distance (meta.json's ``depth_unit``)."""
        return self._reader.depth_unit.value

    def frames(self, *, source: str | None = None) -> Iterator[Frame]:
        reader = self._reader
        frames = (reader.frame(i) for i in range(len(reader)))
        return _as_asked(frames, source=source, radial=self.depth_model is DepthModel.RADIAL)


@dataclass(frozen=True, slots=True, kw_only=True)
class FrameFolder:
    """A single-frame folder: color.png, depth.png and intrinsics.json (one frame, 1 fps)."""

    path: Path
    depth_model: DepthModel = DepthModel.Z

    @staticmethod
    def accepts(path: Path) -> bool:
        return (path / "intrinsics.json").is_file()

    @property
    def name(self) -> str:
        return self.path.name

    @property
    def fps(self) -> float:
        return 1.0

    def __len__(self) -> int:
        return 1

    def frames(self, *, source: str | None = None) -> Iterator[Frame]:
        return _as_asked(self._frames(), source=source, radial=self.depth_model is DepthModel.RADIAL)

    def _frames(self) -> Iterator[Frame]:
        yield load_frame_dir(self.path)


def _read_list(path: Path) -> list[tuple[float, str]]:
    out = []
    for line in path.read_text().splitlines():
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        parts = line.split()
        try:
            out.append((float(parts[0]), parts[1]))
        except (IndexError, ValueError) as err:
            raise FormatError(f"{path}: bad line {line!r}; accepted: 'timestamp path'") from err
    return out


def _tum_pairs(root: Path) -> list[tuple[float, str, str]]:
    rgb, depth = _read_list(root / "rgb.txt"), _read_list(root / "depth.txt")
    stamps = [t for t, _ in depth]
    pairs = []
    for t, c in rgb:
        j = bisect.bisect_left(stamps, t)
        best = min((k for k in (j - 1, j) if 0 <= k < len(stamps)),
                   key=lambda k: abs(stamps[k] - t), default=None)
        if best is not None and abs(stamps[best] - t) <= TUM_MAX_DT_S:
            pairs.append((t, c, depth[best][1]))
    return pairs


@dataclass(frozen=True, slots=True, kw_only=True)
class TumFolder:
    """A TUM RGB-D folder: ``rgb.txt`` and ``depth.txt``, each color image paired with the
    nearest depth stamp within ``TUM_MAX_DT_S``; depth = value / 5000 m.  ``intrinsics``
    replaces the TUM freiburg1 calibration."""

    path: Path
    intrinsics: Intrinsics | None = None
    depth_model: DepthModel = DepthModel.Z
    _pairs: tuple[tuple[float, str, str], ...] = field(init=False, repr=False, compare=False)

    @staticmethod
    def accepts(path: Path) -> bool:
        return (path / "rgb.txt").is_file() and (path / "depth.txt").is_file()

    def __post_init__(self) -> None:
        pairs = tuple(_tum_pairs(self.path))
        if not pairs:
            raise FormatError(f"recording {self.path}: no rgb/depth pair within "
                              f"{TUM_MAX_DT_S * 1000:.0f} ms")
        _set(self, _pairs=pairs)

    @property
    def name(self) -> str:
        return self.path.name

    @property
    def depth_unit(self) -> str:
        """TUM depth is always value / 5000 m."""
        return TUM_DEPTH_UNIT

    @property
    def fps(self) -> float:
        span = self._pairs[-1][0] - self._pairs[0][0]
        return (len(self._pairs) - 1) / span if span > 0 else 30.0

    def __len__(self) -> int:
        return len(self._pairs)

    def frames(self, *, source: str | None = None) -> Iterator[Frame]:
        return _as_asked(self._frames(), source=source, radial=self.depth_model is DepthModel.RADIAL)

    def _frames(self) -> Iterator[Frame]:
        root, k = self.path, self.intrinsics or Intrinsics(*TUM_DEFAULT, 640, 480)
        for i, (t, c, d) in enumerate(self._pairs):
            yield load_frame(root / c, root / d, unit=TUM_DEPTH_UNIT, intrinsics=k,
                             timestamp_ns=round(t * 1e9), sequence=i, source="tum")


@dataclass(frozen=True, slots=True, kw_only=True)
class BagRecording(_ReaderBacked):
    """A ROS bag (ROS 1 ``.bag``, a ROS 2 bag folder, ``.mcap``, ``.db3``), depth registered to
    color by :class:`service.ros.BagReader`.  ``intrinsics`` replaces the color CameraInfo;
    ``depth_model`` (None: ``options``') is applied by the reader."""

    path: Path
    intrinsics: Intrinsics | None = None
    depth_model: DepthModel | None = None
    options: BagOptions | None = None
    _reader: BagReader = field(init=False, repr=False, compare=False)

    @staticmethod
    def accepts(path: Path) -> bool:
        from service.ros.bag import is_bag

        return is_bag(path)

    def __post_init__(self) -> None:
        from service.ros.bag import BagOptions, BagReader

        options = self.options or BagOptions()
        if self.depth_model is not None:
            options = replace(options, depth_model=self.depth_model)
        _set(self, _reader=BagReader(self.path, options=options, color_intrinsics=self.intrinsics))

    def frames(self, *, source: str | None = None) -> Iterator[Frame]:
        return _as_asked(self._reader.frames(), source=source, radial=False)  # bags convert themselves


@dataclass(frozen=True, slots=True, kw_only=True)
class SyntheticRecording:
    """A generated sequence (``synthetic[:SEED[:FRAMES]]``): 4 to 6 objects, 40% moving."""

    seed: int = 0
    n_frames: int = SYNTHETIC_FRAMES
    depth_model: DepthModel = DepthModel.Z

    @staticmethod
    def accepts(spec: str) -> bool:
        return spec == "synthetic" or spec.startswith("synthetic:")

    @classmethod
    def parse(cls, spec: str, *, depth_model: DepthModel = DepthModel.Z) -> SyntheticRecording:
        """``synthetic[:SEED[:FRAMES]]`` as a recording."""
        parts = spec.split(":")[1:]
        try:
            seed = int(parts[0]) if parts else 0
            n = int(parts[1]) if len(parts) > 1 else SYNTHETIC_FRAMES
        except ValueError as err:
            raise FormatError(f"recording {spec!r}: accepted: synthetic[:SEED[:FRAMES]]") from err
        return cls(seed=seed, n_frames=n, depth_model=depth_model)

    @property
    def name(self) -> str:
        return f"synthetic seed {self.seed}"

    @property
    def fps(self) -> float:
        return SYNTHETIC_FPS

    def __len__(self) -> int:
        return self.n_frames

    def frames(self, *, source: str | None = None) -> Iterator[Frame]:
        return _as_asked(self._frames(), source=source, radial=self.depth_model is DepthModel.RADIAL)

    def _frames(self) -> Iterator[Frame]:
        from segmentation.synthetic import SceneConfig, generate_sequence

        cfg = SceneConfig(n_frames=self.n_frames, n_objects=(4, 6), moving_fraction=0.4)
        for frame, _ in generate_sequence(cfg, seed=self.seed):
            yield frame


ACCEPTED = ("a recording folder (meta.json), a TUM RGB-D folder (rgb.txt, depth.txt), a frame "
            "folder, a ROS bag (.bag, a ROS 2 bag folder, .mcap, .db3), synthetic[:SEED[:FRAMES]], "
            "or a RealSense camera: realsense, realsense:SERIAL, realsense:FILE.bag")


def _depth_model(value: DepthModel | str | None, bag: BagOptions | None) -> DepthModel:
    if value is None:
        return bag.depth_model if bag is not None else DepthModel.Z
    try:
        return DepthModel(value)
    except ValueError as err:
        raise ValidationError("depth_model", repr(value),
                              "one of " + ", ".join(m.value for m in DepthModel)) from err


def open_recording(spec: str | Path, *, intrinsics: Intrinsics | None = None,
                   depth_model: DepthModel | str | None = None, bag: BagOptions | None = None,
                   camera_frames: int | None = None) -> FrameSource:
    """Open ``spec``: a path of a supported kind, ``synthetic[:SEED[:FRAMES]]``, or a RealSense
    camera (``realsense``, ``realsense:SERIAL``, ``realsense:FILE.bag``).

    ``intrinsics`` overrides a TUM folder's default calibration or a bag's color CameraInfo;
    ``depth_model`` (``z`` or ``radial``; default: ``bag``'s, else ``z``) says what the depth
    values measure; ``bag`` holds the ROS bag options (topics, sync slop, alignment);
    ``camera_frames`` bounds a camera's frames (default: ``CAMERA_FRAMES`` of
    :mod:`service.camera.realsense` from a live camera, the whole of a playback).
    """
    from service.camera.realsense import RealsenseCamera, parse_spec

    model = _depth_model(depth_model, bag)
    spec = str(spec)
    if SyntheticRecording.accepts(spec):
        return SyntheticRecording.parse(spec, depth_model=model)
    if camera := parse_spec(spec, frames=camera_frames):  # its depth is z from the SDK
        return RealsenseCamera(options=camera)
    p = Path(spec)
    if not p.exists():
        raise FormatError(f"recording {spec}: not found; accepted: {ACCEPTED}")
    if BagRecording.accepts(p):
        return BagRecording(path=p, intrinsics=intrinsics, depth_model=model, options=bag)
    if FolderRecording.accepts(p):
        return FolderRecording(path=p, depth_model=model)
    if TumFolder.accepts(p):
        return TumFolder(path=p, intrinsics=intrinsics, depth_model=model)
    if FrameFolder.accepts(p):
        return FrameFolder(path=p, depth_model=model)
    raise FormatError(f"recording {p}: not a supported kind; accepted: {ACCEPTED}")
