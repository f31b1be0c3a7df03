"""Open a recording of any supported kind as a sequence of frames with its own rate.

Kinds: our recording folder (``meta.json``), a TUM RGB-D folder (``rgb.txt`` and
``depth.txt`` associated by nearest timestamp), a single-frame folder (color.png +
depth.png + intrinsics.json), and ``synthetic[:SEED[:FRAMES]]`` (a generated sequence).
"""

from __future__ import annotations

import bisect
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

from segmentation.errors import FormatError
from segmentation.frame import Frame, Intrinsics
from segmentation.loaders import load_frame
from segmentation.recording import RecordingReader, is_recording, load_frame_dir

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

    def __len__(self) -> int:
        return self.length

    def frames(self, *, source: str | None = None) -> Iterator[Frame]:
        """The frames in order (with ``source`` as their source id if given)."""
        for f in self._frames():
            yield f if source is None else Frame(f.color, f.depth, f.intrinsics, f.channel_order,
                                                 f.timestamp_ns, f.sequence, source, f.pose)

    def _frames(self) -> Iterator[Frame]:
        if self._kind == "recording" and self._path is not None:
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


def open_recording(spec: str, *, intrinsics: Intrinsics | None = None) -> Recording:
    """Open ``spec``: a folder path of a supported kind, or ``synthetic[:SEED[:FRAMES]]``."""
    if spec == "synthetic" or spec.startswith("synthetic:"):
        parts = spec.split(":")[1:]
        try:
            seed = int(parts[0]) if parts else 0
            n = int(parts[1]) if len(parts) > 1 else SYNTHETIC_FRAMES
        except ValueError as err:
            raise FormatError(f"recording {spec!r}: accepted: synthetic[:SEED[:FRAMES]]") from err
        return Recording(f"synthetic seed {seed}", 15.0, n, "synthetic", None, (seed, n))
    p = Path(spec)
    if not p.exists():
        raise FormatError(f"recording {spec}: not found; accepted: a recording folder (meta.json), "
                          "a TUM RGB-D folder (rgb.txt, depth.txt), a frame folder, or "
                          "synthetic[:SEED[:FRAMES]]")
    if is_recording(p):
        reader = RecordingReader(p)
        return Recording(p.name, reader.fps, len(reader), "recording", p)
    if (p / "rgb.txt").is_file() and (p / "depth.txt").is_file():
        pairs = _tum_pairs(p)
        if not pairs:
            raise FormatError(f"recording {p}: no rgb/depth pair within {TUM_MAX_DT_S * 1000:.0f} ms")
        span = pairs[-1][0] - pairs[0][0]
        fps = (len(pairs) - 1) / span if span > 0 else 30.0
        return Recording(p.name, fps, len(pairs), "tum", p, (), intrinsics)
    if (p / "intrinsics.json").is_file():
        return Recording(p.name, 1.0, 1, "frame_dir", p)
    raise FormatError(f"recording {p}: not a recording folder (meta.json), a TUM RGB-D folder "
                      "(rgb.txt + depth.txt) or a frame folder (color, depth, intrinsics.json)")
