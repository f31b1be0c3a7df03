"""``dataset capture``: crops of one object from a recording, as a class folder (no torch).

Every frame is segmented (the rgbd preset, through a :class:`~segmentation.segment.Segmenter`
so a still camera reuses its support plane) and measured; one region is picked as the object
(:class:`~training.capture_pick.Pick`) and cut out exactly as the service cuts the crops it
classifies (the region's square, :func:`~segmentation.regions.crop_square`).  Near-duplicate
crops are dropped.  The rest go to ``DATA_DIR/LABEL/<recording>_<frame>.png``, with
``DATA_DIR/LABEL.manifest.csv`` (recording, frame, box, depth of every crop) and
``DATA_DIR/LABEL.contact_sheet.png`` beside the class folder, where ``train`` (which reads
only sub-folders) never takes them for images.  Captures of other labels into the same
``DATA_DIR`` make a class-folder set ``train`` takes as is; capturing a recording again
into a label replaces that recording's crops and keeps the others'.

Frames come in as any iterable, so this module imports neither the service nor zenoh.
"""

from __future__ import annotations

import contextlib
import csv
import io
import os
import re
import shutil
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray
from tqdm import tqdm

from models.metadata import UNKNOWN
from segmentation.core.errors import OutputError, RgbdDetectError, ValidationError
from segmentation.core.settings import atomic_write_bytes, atomic_write_text, make_dirs
from segmentation.frame import Frame
from segmentation.measure import measure
from segmentation.regions import crop_square
from segmentation.segment import Segmenter
from training.capture_pick import (
    CaptureSettings,
    DuplicateFilter,
    Pick,
    choose_region,
    support_plane,
)
from training.config import DatasetError
from training.data import read_image
from training.reports import contact_sheet_png, encode_png
from training.workdirs import remove_leftovers, work_dir

__all__ = ["CaptureReport", "CaptureSettings", "Pick", "capture", "check_label", "manifest_path",
           "sheet_path"]

_LABEL_RE = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]*")
_LABEL_MAX = 64  # characters of a label (it becomes a folder name and a model class name)
_LABEL_ACCEPTED = (f"1 to {_LABEL_MAX} letters, digits, '_', '-' or '.', starting with a letter or "
                   f"digit, not {UNKNOWN!r} (reserved for what the model does not know)")
_FRAME_DIGITS = 6  # zero-padded frame index in crop names
_BAG_SUFFIXES = (".bag", ".mcap", ".db3")  # dropped from a recording's name in crop names
DUPLICATE = "near-duplicate"
FIELDS = ("recording", "frame", "sequence", "timestamp_ns", "crop", "pick", "box_x", "box_y",
          "box_w", "box_h", "square_x", "square_y", "square_side", "area_px", "depth_m",
          "distance_m", "height_m")


def check_label(label: str) -> str:
    """``label`` if it can name a class folder, else ValidationError."""
    if not (isinstance(label, str) and len(label) <= _LABEL_MAX and _LABEL_RE.fullmatch(label)
            and label != UNKNOWN):
        raise ValidationError("--label", repr(label), _LABEL_ACCEPTED)
    return label


def manifest_path(out_dir: str | os.PathLike[str], label: str) -> Path:
    """Where the manifest of ``label``'s crops lives (beside its class folder)."""
    return Path(out_dir) / f"{label}.manifest.csv"


def sheet_path(out_dir: str | os.PathLike[str], label: str) -> Path:
    """Where the contact sheet of ``label``'s crops lives (beside its class folder)."""
    return Path(out_dir) / f"{label}.contact_sheet.png"


@dataclass(frozen=True, slots=True)
class CaptureReport:
    """What a capture did."""

    label: str
    class_dir: Path
    manifest: Path
    contact_sheet: Path
    frames: int
    kept: int
    skipped: dict[str, int]
    """Frames without a crop, by reason (``near-duplicate``, ``no region``, ...)."""
    total_crops: int
    """Crops of the label in the manifest after the capture (all its recordings)."""
    classes: tuple[str, ...]
    """Class folders of ``DATA_DIR`` after the capture."""


def _read_manifest(path: Path) -> list[dict[str, str]]:
    if not path.is_file():
        return []
    try:
        rows = list(csv.DictReader(io.StringIO(path.read_text(encoding="utf-8"))))
    except (OSError, UnicodeDecodeError, csv.Error) as err:
        raise DatasetError(f"manifest {path}: cannot be read ({err}); move it away to start "
                           "the label afresh") from err
    if rows and not {"recording", "crop"} <= set(rows[0]):
        raise DatasetError(f"manifest {path}: columns {sorted(rows[0])}; accepted: a capture "
                           f"manifest with columns {', '.join(FIELDS)}")
    return rows


def _prefix(name: str, recording: str, rows: list[dict[str, str]]) -> str:
    """A crop-name prefix from the recording's name, unique among the label's recordings."""
    stem = Path(name).name
    for suffix in _BAG_SUFFIXES:
        stem = stem.removesuffix(suffix)
    base = re.sub(r"[^A-Za-z0-9_.-]+", "-", stem).strip("-.") or "recording"
    taken = {Path(r["crop"]).stem.rsplit("_", 1)[0] for r in rows if r["recording"] != recording}
    mine = [Path(r["crop"]).stem.rsplit("_", 1)[0] for r in rows if r["recording"] == recording]
    if mine:
        return mine[0]
    prefix, k = base, 1
    while prefix in taken:
        k += 1
        prefix = f"{base}-{k}"
    return prefix


def _number(v: float) -> str:
    return "" if not np.isfinite(v) else f"{v:.4f}"


def _crops(frames: Iterable[Frame], tmp: Path, *, label: str, recording: str, prefix: str,
           settings: CaptureSettings, total: int | None, progress: bool,
           ) -> tuple[list[dict[str, str]], dict[str, int], int]:
    """Crops of the object written into ``tmp``: their manifest rows, skip counts, frames."""
    segmenter = Segmenter(settings.segment)
    dedupe = DuplicateFilter(settings)
    rows: list[dict[str, str]] = []
    skipped: dict[str, int] = {}
    n = 0
    for i, frame in enumerate(tqdm(frames, total=total, desc=f"capture {label}", unit="frame",
                                   disable=not progress)):
        n += 1
        try:
            regions = segmenter(frame)
        except RgbdDetectError as err:
            why = f"segmentation failed ({err})"
            skipped[why] = skipped.get(why, 0) + 1
            continue
        m = measure(frame, regions)
        plane = support_plane(segmenter.plane(frame.source), settings)
        k, why = choose_region(regions, m, plane, settings=settings)
        if k is None:
            skipped[why] = skipped.get(why, 0) + 1
            continue
        crop = crop_square(frame.bgr(), regions.squares[k], size=settings.size or None)
        bx, by, bw, bh = (int(v) for v in regions.boxes[k])
        depth = float(m.depth_m[k])
        if dedupe.is_duplicate(crop, (bx, by, bw, bh), depth):
            skipped[DUPLICATE] = skipped.get(DUPLICATE, 0) + 1
            continue
        dedupe.add(crop, (bx, by, bw, bh), depth)
        name = f"{prefix}_{i:0{_FRAME_DIGITS}d}.png"
        try:
            (tmp / name).write_bytes(encode_png(crop))
        except OSError as err:
            raise OutputError(f"{tmp / name}: cannot write ({err.strerror or err})") from err
        sx, sy, side = (int(v) for v in regions.squares[k])
        height = float(plane.signed_distance(m.xyz_m[k:k + 1])[0]) if plane is not None else np.nan
        rows.append({
            "recording": recording, "frame": str(i), "sequence": str(frame.sequence),
            "timestamp_ns": str(frame.timestamp_ns), "crop": f"{label}/{name}",
            "pick": settings.pick.value, "box_x": str(bx), "box_y": str(by), "box_w": str(bw),
            "box_h": str(bh), "square_x": str(sx), "square_y": str(sy), "square_side": str(side),
            "area_px": str(int(regions.areas[k])), "depth_m": _number(depth),
            "distance_m": _number(float(m.distance_m[k])), "height_m": _number(height)})
    return rows, skipped, n


def _no_crops(name: str, n: int, skipped: dict[str, int], settings: CaptureSettings) -> DatasetError:
    if n == 0:
        return DatasetError(f"recording {name}: no frames; accepted: a recording with at least "
                            "one color+depth frame")
    why = ", ".join(f"{k}: {v}" for k, v in sorted(skipped.items(), key=lambda kv: -kv[1]))
    other = ", ".join(p.value for p in Pick if p is not settings.pick)
    return DatasetError(
        f"recording {name}: no crop of the object in {n} frame(s) ({why}); accepted: one "
        f"object in view, at least {settings.min_area_fraction:.1%} of the image and not cut off "
        f"by its border; try --pick {other.replace(', ', ' or ')}, or check the depth "
        "(--depth-model, --align, --intrinsics)")


def _sheet(out: Path, label: str, rows: list[dict[str, str]]) -> bytes:
    groups: dict[str, list[tuple[NDArray[np.uint8], str]]] = {}
    for r in rows:
        img = read_image(out / r["crop"])
        if img is not None:
            groups.setdefault(r["recording"], []).append((img, f"frame {r['frame']}"))
    return contact_sheet_png([(f"{label}: {Path(rec).name}", items)
                              for rec, items in groups.items()])


def _install(tmp: Path, out: Path, label: str, recording: str, old: list[dict[str, str]],
             new: list[dict[str, str]]) -> list[dict[str, str]]:
    """Move the new crops into the class folder (replacing this recording's old ones), then
    write the contact sheet and, last, the manifest.  Returns the label's manifest rows."""
    class_dir = make_dirs(out / label)
    fresh = {Path(r["crop"]).name for r in new}
    try:
        for r in old:
            if r["recording"] == recording and Path(r["crop"]).name not in fresh:
                (class_dir / Path(r["crop"]).name).unlink(missing_ok=True)
        for name in sorted(fresh):
            os.replace(tmp / name, class_dir / name)
    except OSError as err:
        raise OutputError(f"class folder {class_dir}: cannot write ({err.strerror or err})") from err
    rows = [r for r in old if r["recording"] != recording] + new
    atomic_write_bytes(sheet_path(out, label), _sheet(out, label, rows))
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=list(FIELDS), extrasaction="ignore", restval="")
    writer.writeheader()
    writer.writerows(rows)
    atomic_write_text(manifest_path(out, label), buf.getvalue())
    return rows


def capture(frames: Iterable[Frame], *, label: str, out_dir: str | os.PathLike[str],
            recording: str, name: str | None = None, settings: CaptureSettings | None = None,
            total: int | None = None, progress: bool = True) -> CaptureReport:
    """Capture the object of ``frames`` (one recording) as class ``label`` into ``out_dir``.

    ``recording`` identifies the recording in the manifest (its path): capturing the same
    one again replaces its crops.  ``name`` (default: ``recording``'s last part) names the
    crops; ``total`` is the frame count for the progress bar.  DatasetError, with nothing
    written, when no frame gives a crop.
    """
    s = settings or CaptureSettings()
    check_label(label)
    created = not Path(out_dir).exists()
    out = make_dirs(out_dir)
    if (out / label).exists() and not (out / label).is_dir():
        raise DatasetError(f"class folder {out / label}: is a file; accepted: a folder or nothing")
    display = name or Path(recording).name or recording
    old = _read_manifest(manifest_path(out, label))
    prefix = _prefix(display, recording, old)
    try:
        remove_leftovers(out, label, "capture")  # of captures killed outright
        tmp = work_dir(out, label, "capture")
    except OSError as err:
        raise OutputError(f"data folder {out}: cannot write ({err.strerror or err})") from err
    try:
        new, skipped, n = _crops(frames, tmp, label=label, recording=recording, prefix=prefix,
                                 settings=s, total=total, progress=progress)
        if not new:
            raise _no_crops(display, n, skipped, s)
        rows = _install(tmp, out, label, recording, old, new)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        if created:
            with contextlib.suppress(OSError):
                out.rmdir()  # only if still empty: a failed first capture leaves no folder
        raise
    shutil.rmtree(tmp, ignore_errors=True)
    classes = tuple(sorted(p.name for p in out.iterdir() if p.is_dir() and not p.name.startswith(".")))
    return CaptureReport(label, out / label, manifest_path(out, label), sheet_path(out, label), n,
                         len(new), skipped, len(rows), classes)
