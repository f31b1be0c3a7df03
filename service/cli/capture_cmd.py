"""``rgbd-detect dataset capture RECORDING --label NAME --out DATA_DIR``: one object's crops.

The recording is opened here (bags, TUM folders, our folders: the flags ``detect`` takes);
the capture itself is :func:`training.capture.capture`, which imports no torch.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from service.cli.recording_args import add_recording_flags, open_from_args

__all__ = ["PICKS", "register"]

#: the values of training.capture.Pick, spelled here so ``--help`` imports no OpenCV
PICKS = ("nearest", "largest", "center")


def register(dataset_sub: Any) -> None:
    """Add ``capture`` to the ``dataset`` subcommands."""
    c = dataset_sub.add_parser(
        "capture", help="crops of one object from a recording, as a class folder",
        description="Segment every frame of a recording of one object (on a table or held in "
        "view; our folder format, a TUM RGB-D folder or a ROS bag), pick the object's region, "
        "crop it as the service does, drop near-duplicates and write DATA_DIR/NAME/*.png with "
        "DATA_DIR/NAME.manifest.csv and DATA_DIR/NAME.contact_sheet.png. Capture each object "
        "into the same DATA_DIR, then `rgbd-detect train DATA_DIR`.")
    c.add_argument("recording", metavar="RECORDING")
    c.add_argument("--label", required=True, metavar="NAME", help="class name (the folder)")
    c.add_argument("--out", required=True, type=Path, metavar="DATA_DIR", help="data folder")
    c.add_argument("--pick", choices=PICKS, default=None,
                   help="the object's region: nearest above the support surface (default), "
                   "largest near the image centre, or closest to the centre")
    c.add_argument("--config", type=Path, help="TOML file with a [capture] table")
    c.add_argument("--quiet", action="store_true", help="no progress bar")
    add_recording_flags(c)
    c.set_defaults(handler=run)


def run(args: argparse.Namespace) -> int:
    from training.capture import Pick, capture, check_label
    from training.capture_pick import CaptureSettings
    from training.config import load_section

    label = check_label(args.label)
    settings = load_section(CaptureSettings, args.config, "capture",
                            {"pick": Pick(args.pick) if args.pick else None})
    rec = open_from_args(args, args.recording)
    path = Path(args.recording)
    key = str(path.resolve()) if path.exists() else str(args.recording)
    r = capture(rec.frames(), label=label, out_dir=args.out, recording=key, name=rec.name,
                settings=settings, total=len(rec), progress=not args.quiet)
    why = ", ".join(f"{k}: {v}" for k, v in sorted(r.skipped.items(), key=lambda kv: -kv[1]))
    print(f"dataset capture: kept {r.kept} crops of {label!r} from {r.frames} frames"
          f" (skipped {sum(r.skipped.values())}: {why or 'none'}); {r.total_crops} in {r.class_dir}")
    print(f"  review {r.contact_sheet}; details in {r.manifest}; classes in {args.out}: "
          f"{', '.join(r.classes)}")
    return 0
