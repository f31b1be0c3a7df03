"""Open a recording of any supported kind as a sequence of frames with its own rate.

Kinds: our recording folder (``meta.json``), a TUM RGB-D folder (``rgb.txt`` and
``depth.txt`` associated by nearest timestamp), a single-frame folder (color.png +
depth.png + intrinsics.json), a ROS bag (ROS 1 ``.bag``, a ROS 2 bag folder with
``metadata.yaml``, or a ROS 2 ``.mcap``/``.db3`` file; depth registered to color, see
:mod:`service.ros`), and ``synthetic[:SEED[:FRAMES]]`` (a generated sequence).

``depth_model="radial"`` converts every kind's depth from distance-along-the-ray
(time-of-flight) to z-depth.  See docs/recordings.md.
"""

from __future__ import annotations

import bisect
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from segmentation.errors import FormatError, ValidationError
from segmentation.frame import Frame, Intrinsics
from segmentation.loaders import load_frame
from segmentation.recording import RecordingReader, is_recording, load_frame_dir
from segmentation.registration import DepthModel, to_z_depth

if TYPE_CHECKING:
    from service.ros.bag import BagOptions, BagReader

__all__ = ["Recording", "open_recording"]

#: TUM freiburg1 defaults (the benchmark's published calibration); override with --intrinsics
TUM_DEFAULT = (517.3, 516.5, 318.6, 255.3)
TUM_MAX_DT_S = 0.02  # color and depth stamps further apart than this are not paired
SYNTHETIC_FRAMES = 150  # frames of a generated sequence when not given (10 s at 15 fps)


@dataclass(frozen=True, slots=True)
class Recording:
    """Frames (loaded lazily by iteration) with the recording's rate."""

    name: str
    fps: float
    length: int
    _kind: str
    _path: Path | None
    _args: tuple[int, ...] = ()
    _intrinsics: Intrinsics | None = None
    _depth_model: DepthModel = DepthModel.Z
    _bag: BagReader | None = None

    def __len__(self) -> int:
        return self.length

    def frames(self, *, source: str | None = None) -> Iterator[Frame]:
        """The frames in order (with ``source`` as their source id if given)."""
        radial = self._depth_model is DepthModel.RADIAL and self._bag is None  # bags convert themselves
        for f in self._frames():
            if source is None and not radial:
                yield f
                continue
            depth = to_z_depth(f.depth, f.intrinsics, DepthModel.RADIAL) if radial else f.depth
            yield Frame(f.color, depth, f.intrinsics, f.channel_order, f.timestamp_ns, f.sequence,
                        source or f.source, f.pose)

    def _frames(self) -> Iterator[Frame]:
        if self._bag is not None:
            yield from self._bag.frames()
        elif self._kind == "recording" and self._path is not None:
            reader = RecordingReader(self._path)
            for i in range(len(reader)):
                yield reader.frame(i)
        elif self._kind == "frame_dir" and self._path is not None:
            yield load_frame_dir(self._path)
        elif self._kind == "tum" and self._path is not None:
            yield from _tum_frames(self._path, self._intrinsics)
        else:
            from segmentation.synthetic import SceneConfig, generate_sequence

            seed, n = self._args
            cfg = SceneConfig(n_frames=n, n_objects=(4, 6), moving_fraction=0.4)
            for frame, _ in generate_sequence(cfg, seed=seed):
                yield frame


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


def _tum_frames(root: Path, intr: Intrinsics | None) -> Iterator[Frame]:
    for i, (t, c, d) in enumerate(_tum_pairs(root)):
        k = intr or Intrinsics(*TUM_DEFAULT, 640, 480)
        yield load_frame(root / c, root / d, unit="tum", intrinsics=k, timestamp_ns=round(t * 1e9),
                         sequence=i, source="tum")


ACCEPTED = ("a recording folder (meta.json), a TUM RGB-D folder (rgb.txt, depth.txt), a frame "
            "folder, a ROS bag (.bag, a ROS 2 bag folder, .mcap, .db3), or synthetic[:SEED[:FRAMES]]")


def _depth_model(value: DepthModel | str | None, bag: BagOptions | None) -> DepthModel:
    if value is None:
        return bag.depth_model if bag is not None else DepthModel.Z
    try:
        return DepthModel(value)
    except ValueError as err:
        raise ValidationError("depth_model", repr(value),
                              "one of " + ", ".join(m.value for m in DepthModel)) from err


def _open_bag(p: Path, *, intrinsics: Intrinsics | None, model: DepthModel, bag: BagOptions | None
              ) -> Recording:
    from dataclasses import replace

    from service.ros.bag import BagOptions, BagReader

    options = replace(bag or BagOptions(), depth_model=model)
    reader = BagReader(p, options=options, color_intrinsics=intrinsics)
    return Recording(p.name, reader.fps, len(reader), "rosbag", p, (), intrinsics, model, reader)


def open_recording(spec: str | Path, *, intrinsics: Intrinsics | None = None,
                   depth_model: DepthModel | str | None = None, bag: BagOptions | None = None) -> Recording:
    """Open ``spec``: a path of a supported kind, or ``synthetic[:SEED[:FRAMES]]``.

    ``intrinsics`` overrides a TUM folder's default calibration or a bag's color CameraInfo;
    ``depth_model`` (``z`` or ``radial``; default: ``bag``'s, else ``z``) says what the depth
    values measure; ``bag`` holds the ROS bag options (topics, sync slop, alignment).
    """
    model = _depth_model(depth_model, bag)
    spec = str(spec)
    if spec == "synthetic" or spec.startswith("synthetic:"):
        parts = spec.split(":")[1:]
        try:
            seed = int(parts[0]) if parts else 0
            n = int(parts[1]) if len(parts) > 1 else SYNTHETIC_FRAMES
        except ValueError as err:
            raise FormatError(f"recording {spec!r}: accepted: synthetic[:SEED[:FRAMES]]") from err
        return Recording(f"synthetic seed {seed}", 15.0, n, "synthetic", None, (seed, n), None, model)
    p = Path(spec)
    if not p.exists():
        raise FormatError(f"recording {spec}: not found; accepted: {ACCEPTED}")
    from service.ros.bag import is_bag

    if is_bag(p):
        return _open_bag(p, intrinsics=intrinsics, model=model, bag=bag)
    if is_recording(p):
        reader = RecordingReader(p)
        return Recording(p.name, reader.fps, len(reader), "recording", p, (), None, model)
    if (p / "rgb.txt").is_file() and (p / "depth.txt").is_file():
        pairs = _tum_pairs(p)
        if not pairs:
            raise FormatError(f"recording {p}: no rgb/depth pair within {TUM_MAX_DT_S * 1000:.0f} ms")
        span = pairs[-1][0] - pairs[0][0]
        fps = (len(pairs) - 1) / span if span > 0 else 30.0
        return Recording(p.name, fps, len(pairs), "tum", p, (), intrinsics, model)
    if (p / "intrinsics.json").is_file():
        return Recording(p.name, 1.0, 1, "frame_dir", p, (), None, model)
    raise FormatError(f"recording {p}: not a supported kind; accepted: {ACCEPTED}")
