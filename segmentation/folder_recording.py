"""rgbd-detect's own folder formats for color + depth + intrinsics (demo, tests, replay).

Recording folder (:func:`write_recording`, :class:`RecordingReader`)::

    rec/
      meta.json         {"format": "rgbd-detect-recording", "version": 1,
                         "intrinsics": {"fx", "fy", "cx", "cy", "width", "height", "distortion"},
                         "depth_unit": "mm", "fps": 15.0, "source": "name",
                         "frames": [{"index": 0, "timestamp_ns": 0, "sequence": 0,
                                     "color": "color/000000.png", "depth": "depth/000000.png",
                                     "truth": "truth/000000.json" (optional),
                                     "pose": 4x4 camera-to-world list (optional)}, ...]}
      color/000000.png  8-bit BGR (or .jpg)
      depth/000000.png  uint16 millimetres, 0 = no reading
      truth/000000.json optional per-frame ground truth (an opaque JSON object to this module)

Every file is written atomically and meta.json last, so a folder without meta.json is not
(yet) a recording.  The reader accepts any ``depth_unit`` of :class:`DepthFileEncoding`.

The single-frame folder (:func:`write_frame_dir`, :func:`load_frame_dir`) and the depth
quantisation are in :mod:`segmentation.frame_dir` (re-exported here).
"""

from __future__ import annotations

import copy
import json
import math
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path, PurePosixPath
from typing import Any, TypeGuard

import numpy as np
from numpy.typing import NDArray
from tqdm import tqdm

from segmentation.core.errors import ValidationError, describe
from segmentation.core.settings import atomic_write_bytes, make_dirs
from segmentation.frame import Frame, Intrinsics
from segmentation.frame_dir import (
    ColorFormat,
    depth_to_mm,
    encode_image,
    json_bytes,
    load_frame_dir,
    parse_color_format,
    write_frame_dir,
)
from segmentation.loaders import DepthFileEncoding, PathLike, format_error, load_frame

__all__ = [
    "RECORDING_FORMAT",
    "RECORDING_VERSION",
    "ColorFormat",
    "RecordingReader",
    "depth_to_mm",
    "is_recording",
    "load_frame_dir",
    "write_frame_dir",
    "write_recording",
]

RECORDING_FORMAT = "rgbd-detect-recording"  # meta.json "format" marker
RECORDING_VERSION = 1  # meta.json "version" this module writes and reads
META_NAME = "meta.json"  # the recording's index, written last
COLOR_DIR, DEPTH_DIR, TRUTH_DIR = "color", "depth", "truth"  # per-frame sub-folders
INDEX_DIGITS = 6  # zero-padded width of per-frame file names (000000.png)
POSE_ACCEPTED = "a finite 4x4 list of numbers (camera-to-world)"


def _is_positive_number(value: object) -> TypeGuard[float]:
    return bool(isinstance(value, (int, float, np.integer, np.floating))
                and not isinstance(value, bool) and math.isfinite(value) and value > 0)


def _read_json_object(path: Path, source: str) -> dict[str, Any]:
    try:
        data = json.loads(path.read_bytes())
    except FileNotFoundError as err:
        raise format_error(source, "no such file", "an existing JSON file") from err
    except (OSError, ValueError) as err:  # ValueError: invalid JSON or UTF-8
        raise format_error(source, f"unreadable or invalid JSON ({err})",
                           "a JSON object") from err
    if not isinstance(data, dict):
        raise format_error(source, f"a JSON {type(data).__name__}", "a JSON object")
    return data


def _prepare_folder(root: Path, overwrite: bool) -> None:
    if root.exists() and not root.is_dir():
        raise ValidationError("path", f"{root} (a file)", "a folder path for the recording")
    if root.is_dir() and any(root.iterdir()):
        if not overwrite:
            raise ValidationError("path", f"{root} (not empty)",
                                  "a new or empty folder, or overwrite=True")
        (root / META_NAME).unlink(missing_ok=True)  # no longer a recording until rewritten
    make_dirs(root)


def _check_consistent(i: int, frame: object, first: Frame | None, last_ts: int) -> Frame:
    if not isinstance(frame, Frame):
        raise ValidationError(f"frames[{i}]", describe(frame), "a Frame")
    if first is not None:
        if frame.intrinsics != first.intrinsics:
            raise ValidationError(f"frames[{i}].intrinsics", frame.intrinsics,
                                  f"the first frame's {first.intrinsics} (one camera)")
        if frame.source != first.source:
            raise ValidationError(f"frames[{i}].source", repr(frame.source),
                                  f"the first frame's {first.source!r}")
    if frame.timestamp_ns < last_ts:
        raise ValidationError(f"frames[{i}].timestamp_ns", frame.timestamp_ns,
                              f">= the previous frame's {last_ts} (non-decreasing)")
    return frame


def write_recording(
    path: PathLike, frames: Iterable[Frame], *, fps: float,
    truth: Iterable[Mapping[str, Any] | None] | None = None,
    color_format: ColorFormat | str = ColorFormat.PNG, progress: bool = False,
    overwrite: bool = False,
) -> int:
    """Write ``frames`` (one camera, non-decreasing timestamps) as a recording folder.

    ``truth``, if given, yields one JSON-serialisable dict (or None) per frame.  Each file is
    written atomically and meta.json last.  Returns the number of frames written.
    """
    fmt = parse_color_format(color_format)
    if not _is_positive_number(fps):
        raise ValidationError("fps", describe(fps), "a finite number > 0")
    root = Path(path)
    _prepare_folder(root, overwrite)
    truths: Iterator[Mapping[str, Any] | None] | None = iter(truth) if truth is not None else None
    sentinel: Any = object()  # marks an exhausted truth iterator
    entries: list[dict[str, Any]] = []
    first: Frame | None = None
    for i, item in enumerate(tqdm(frames, desc="recording", unit="frame", disable=not progress)):
        frame = _check_consistent(i, item, first, entries[-1]["timestamp_ns"] if entries else 0)
        if first is None:
            first = frame
        stem = f"{i:0{INDEX_DIGITS}d}"
        entry: dict[str, Any] = {
            "index": i, "timestamp_ns": frame.timestamp_ns, "sequence": frame.sequence,
            "color": f"{COLOR_DIR}/{stem}.{fmt.value}", "depth": f"{DEPTH_DIR}/{stem}.png"}
        atomic_write_bytes(root / entry["color"],
                           encode_image(frame.bgr(), f".{fmt.value}", f"frames[{i}].color"))
        atomic_write_bytes(root / entry["depth"],
                           encode_image(depth_to_mm(frame.depth), ".png", f"frames[{i}].depth"))
        if truths is not None:
            t = next(truths, sentinel)
            if t is sentinel:
                raise ValidationError("truth", f"{i} entries", "one entry per frame")
            if t is not None:
                if not isinstance(t, Mapping):
                    raise ValidationError(f"truth[{i}]", describe(t), "a dict or None")
                entry["truth"] = f"{TRUTH_DIR}/{stem}.json"
                atomic_write_bytes(root / entry["truth"], json_bytes(dict(t), f"truth[{i}]"))
        if frame.pose is not None:
            entry["pose"] = np.asarray(frame.pose).tolist()
        entries.append(entry)
    if first is None:
        raise ValidationError("frames", "no frames", "at least one Frame")
    if truths is not None and next(truths, sentinel) is not sentinel:
        raise ValidationError("truth", "more entries than frames", "one entry per frame")
    meta = {"format": RECORDING_FORMAT, "version": RECORDING_VERSION,
            "intrinsics": first.intrinsics.to_dict(), "depth_unit": DepthFileEncoding.MM.value,
            "fps": float(fps), "source": first.source, "frames": entries}
    atomic_write_bytes(root / META_NAME, json_bytes(meta, "meta"))
    return len(entries)


def is_recording(path: PathLike) -> bool:
    """Whether ``path`` holds a meta.json marked as an rgbd-detect recording (any version)."""
    try:
        data = json.loads((Path(path) / META_NAME).read_bytes())
    except (OSError, ValueError):  # missing, unreadable or not JSON
        return False
    return isinstance(data, dict) and data.get("format") == RECORDING_FORMAT


@dataclass(frozen=True, slots=True)
class _Entry:
    timestamp_ns: int
    sequence: int
    color: Path
    depth: Path
    truth: Path | None
    pose: NDArray[np.float64] | None


def _int_field(source: str, field: str, value: object) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < 0:
        raise format_error(f"{source}: {field}", describe(value), "an integer >= 0")
    return value


def _rel_path(root: Path, source: str, field: str, value: object) -> Path:
    parts = PurePosixPath(value).parts if isinstance(value, str) else ()
    if not parts or PurePosixPath(str(value)).is_absolute() or ".." in parts:
        raise format_error(f"{source}: {field}", describe(value),
                           "a relative path inside the recording folder")
    return root.joinpath(*parts)


def _parse_entry(root: Path, source: str, i: int, raw: object) -> _Entry:
    where = f"frames[{i}]"
    if not isinstance(raw, dict):
        raise format_error(f"{source}: {where}", describe(raw), "a JSON object")
    missing = [k for k in ("index", "timestamp_ns", "color", "depth") if k not in raw]
    if missing:
        raise format_error(f"{source}: {where}", f"keys {sorted(raw)}", f"also {missing}")
    if _int_field(source, f"{where}.index", raw["index"]) != i:
        raise format_error(f"{source}: {where}.index", raw["index"], f"{i} (frames in order)")
    pose = None
    if raw.get("pose") is not None:
        try:
            pose = np.array(raw["pose"], dtype=np.float64)
        except (TypeError, ValueError) as err:
            raise format_error(f"{source}: {where}.pose", describe(raw["pose"]),
                               POSE_ACCEPTED) from err
        if pose.shape != (4, 4) or not np.isfinite(pose).all():
            raise format_error(f"{source}: {where}.pose", describe(pose), POSE_ACCEPTED)
    return _Entry(
        timestamp_ns=_int_field(source, f"{where}.timestamp_ns", raw["timestamp_ns"]),
        sequence=_int_field(source, f"{where}.sequence", raw.get("sequence", i)),
        color=_rel_path(root, source, f"{where}.color", raw["color"]),
        depth=_rel_path(root, source, f"{where}.depth", raw["depth"]),
        truth=(None if raw.get("truth") is None
               else _rel_path(root, source, f"{where}.truth", raw["truth"])),
        pose=pose)


class RecordingReader:
    """Random access to a recording folder written by :func:`write_recording`.

    The meta.json is read and checked on construction; images are read lazily per frame.
    """

    def __init__(self, path: PathLike) -> None:
        self._root = Path(path)
        meta_path = self._root / META_NAME
        source = f"recording {meta_path}"
        data = _read_json_object(meta_path, source)
        if data.get("format") != RECORDING_FORMAT:
            raise format_error(f"{source}: format", describe(data.get("format")),
                               repr(RECORDING_FORMAT))
        if data.get("version") != RECORDING_VERSION or isinstance(data.get("version"), bool):
            raise format_error(f"{source}: version", describe(data.get("version")),
                               f"{RECORDING_VERSION} (this reader's version)")
        self._intrinsics = self._parse_intrinsics(source, data.get("intrinsics"))
        try:
            self._unit = DepthFileEncoding(str(data.get("depth_unit")))
        except ValueError as err:
            raise format_error(f"{source}: depth_unit", describe(data.get("depth_unit")),
                               ", ".join(repr(e.value) for e in DepthFileEncoding)) from err
        fps = data.get("fps")
        if not _is_positive_number(fps):
            raise format_error(f"{source}: fps", describe(fps), "a finite number > 0")
        self._fps = float(fps)
        name = data.get("source")
        if not isinstance(name, str) or not name:
            raise format_error(f"{source}: source", describe(name), "a non-empty string")
        self._source = name
        frames = data.get("frames")
        if not isinstance(frames, list):
            raise format_error(f"{source}: frames", describe(frames), "a list of frame entries")
        self._entries = [_parse_entry(self._root, source, i, e) for i, e in enumerate(frames)]
        self._meta: dict[str, Any] = data

    @staticmethod
    def _parse_intrinsics(source: str, raw: object) -> Intrinsics:
        if not isinstance(raw, dict):
            raise format_error(f"{source}: intrinsics", describe(raw), "a JSON object")
        try:
            return Intrinsics.from_dict(raw)
        except (ValidationError, TypeError) as err:
            raise format_error(f"{source}: intrinsics", err, "fx, fy, cx, cy > 0, width, "
                               "height, distortion (list)") from err

    @property
    def path(self) -> Path:
        """The recording folder."""
        return self._root

    @property
    def meta(self) -> dict[str, Any]:
        """A copy of the parsed meta.json."""
        return copy.deepcopy(self._meta)

    @property
    def intrinsics(self) -> Intrinsics:
        """The camera of every frame."""
        return self._intrinsics

    @property
    def fps(self) -> float:
        """Nominal frame rate."""
        return self._fps

    @property
    def source(self) -> str:
        """Camera / source name, given to every frame."""
        return self._source

    @property
    def depth_unit(self) -> DepthFileEncoding:
        """Encoding of the stored depth images."""
        return self._unit

    def __len__(self) -> int:
        return len(self._entries)

    def _entry(self, i: int) -> _Entry:
        n = len(self._entries)
        if isinstance(i, bool) or not isinstance(i, int) or not -n <= i < n:
            raise ValidationError("index", describe(i), f"an integer in [-{n}, {n})")
        return self._entries[i]

    def frame(self, i: int) -> Frame:
        """Frame ``i`` (negative counts from the end), depth in metres (NaN = no reading)."""
        e = self._entry(i)
        return load_frame(e.color, e.depth, unit=self._unit, intrinsics=self._intrinsics,
                          timestamp_ns=e.timestamp_ns, sequence=e.sequence,
                          source=self._source, pose=e.pose)

    def truth(self, i: int) -> dict[str, Any] | None:
        """Ground truth of frame ``i``, or None if the recording has none for it."""
        e = self._entry(i)
        return None if e.truth is None else _read_json_object(e.truth, f"truth file {e.truth}")

    def __iter__(self) -> Iterator[Frame]:
        for i in range(len(self._entries)):
            yield self.frame(i)

    def __repr__(self) -> str:
        return f"RecordingReader({str(self._root)!r}, frames={len(self)}, source={self._source!r})"
