"""Recording options shared by ``replay``, ``detect``, ``predict`` and ``dataset capture`` (bags,
TUM folders, depth model, cameras)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

from service.camera.realsense import CAMERA_FRAMES

if TYPE_CHECKING:
    from segmentation.frame import Intrinsics
    from service.recording_sources import FrameSource

__all__ = ["add_recording_flags", "check_recording_unit", "open_from_args"]

_INTRINSICS_FILES = {".json", ".yaml", ".yml"}  # camera_info / OpenCV YAML or our JSON
_TUM_SIZE = (640, 480)  # image size for FX,FY,CX,CY given on the command line (TUM, Kinect)


def add_recording_flags(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("recording")
    g.add_argument("--depth-model", choices=["z", "radial"], default=None,
                   help="what the depth values measure: z-depth (default) or radial distance "
                   "along the ray (time-of-flight sensors)")
    g.add_argument("--intrinsics", default=None, metavar="FX,FY,CX,CY|FILE",
                   help="override the recording's color intrinsics (e.g. a TUM sequence's): four "
                   "numbers for 640x480, or a camera_info / OpenCV YAML or JSON file")
    g.add_argument("--color-topic", default=None, help="bags: color image topic (auto-detected)")
    g.add_argument("--depth-topic", default=None, help="bags: depth image topic (auto-detected)")
    g.add_argument("--slop", type=float, default=None, metavar="S",
                   help="bags: largest color/depth stamp difference for a pair (default 0.15 s)")
    g.add_argument("--align", choices=["color", "depth", "none"], default=None,
                   help="bags: register depth to color (default), color to depth, or neither")
    g.add_argument("--camera-frames", type=int, default=None, metavar="N",
                   help="cameras (realsense[:SERIAL]): frames to take (default "
                   f"{CAMERA_FRAMES}); realsense:FILE.bag: at most N (default: the whole file)")


def open_from_args(args: argparse.Namespace, spec: str) -> FrameSource:
    """``open_recording`` with the flags of :func:`add_recording_flags`."""
    from segmentation.frame import Intrinsics
    from segmentation.loaders import read_intrinsics
    from service.recording_sources import open_recording
    from service.ros import Align, BagOptions

    bag_kw: dict[str, Any] = {}
    if args.color_topic:
        bag_kw["color_topic"] = args.color_topic
    if args.depth_topic:
        bag_kw["depth_topic"] = args.depth_topic
    if args.slop is not None:
        bag_kw["slop_s"] = args.slop
    if args.align:
        bag_kw["align"] = Align(args.align)
    intr = None
    if args.intrinsics:
        if Path(args.intrinsics).suffix.lower() in _INTRINSICS_FILES:  # e.g. from `calibrate --out`
            intr = read_intrinsics(args.intrinsics)
        else:
            intr = Intrinsics.parse(args.intrinsics, width=_TUM_SIZE[0], height=_TUM_SIZE[1])
    rec = open_recording(spec, intrinsics=intr, depth_model=args.depth_model,
                         bag=BagOptions(**bag_kw) if bag_kw else None,
                         camera_frames=getattr(args, "camera_frames", None))
    check_recording_unit(rec, command=getattr(args, "command", None) or "")
    return rec


def check_recording_unit(rec: FrameSource, *, command: str) -> None:
    """Warn once (one stderr line, with the fix) when the first frame of a recording that
    declares its depth unit (our folder's meta.json, a TUM folder) is implausible for it."""
    from segmentation.folder_recording import META_NAME
    from service.recording_sources import FolderRecording, TumFolder
    from service.units_check import depth_unit_warning

    if isinstance(rec, FolderRecording):
        meta = rec.path / META_NAME

        def fix(unit: str) -> str:
            return f'set "depth_unit": "{unit}" in {meta}' if unit else f"check {meta}"
    elif isinstance(rec, TumFolder):
        def fix(unit: str) -> str:
            return ("a TUM folder is read as value/5000; convert its depth images"
                    + (f" from {unit}" if unit else ""))
    else:  # bags say their own depth unit; generated scenes are right by construction
        return
    first = next(iter(rec.frames()), None)
    if first is None:
        return
    warning = depth_unit_warning(first.depth, unit=rec.depth_unit, command=command,
                                 where=f"recording {rec.path}", fix=fix)
    if warning:
        print(warning, file=sys.stderr)


def intrinsics_for_image(text: str, color: Path) -> Intrinsics:
    """``--intrinsics`` for one image pair: FX,FY,CX,CY or a JSON / camera_info YAML file, at
    the size of the color image ``color``."""
    from segmentation.frame import Intrinsics
    from segmentation.loaders import read_color, read_intrinsics

    h, w = read_color(color).shape[:2]
    if Path(text).suffix.lower() in _INTRINSICS_FILES:
        return read_intrinsics(text, width=w, height=h)
    return Intrinsics.parse(text, width=w, height=h)
