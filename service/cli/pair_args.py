"""COLOR DEPTH image pairs on the command line (``segment``, ``predict``), registered or not."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from segmentation.frame import Frame

__all__ = ["add_pair_flags", "load_pair"]

_INTRINSICS_FILES = {".json", ".yaml", ".yml"}  # what read_intrinsics reads


def add_pair_flags(p: argparse.ArgumentParser) -> None:
    """``--depth-intrinsics`` and ``--depth-to-color``: register a depth image taken by a
    separate depth camera (raw Kinect / NYU dumps) into the color image on loading."""
    g = p.add_argument_group(
        "unregistered depth", "when the depth image is in its own camera's view (a raw Kinect "
        "dump, NYU Depth v2 raw frames), give both to register it into the color image")
    g.add_argument("--depth-intrinsics", default=None, metavar="FILE",
                   help="the depth camera's intrinsics: a JSON or camera_info / OpenCV YAML file "
                   "(the depth image's size, with its distortion)")
    g.add_argument("--depth-to-color", default=None, metavar="FILE",
                   help="extrinsic JSON/TOML with the key depth_to_color (or color_to_depth): "
                   "a 4x4 rigid transform in metres, as `calibrate` writes it")


def load_pair(args: argparse.Namespace, color: Path, depth: Path) -> Frame:
    """The frame of a COLOR DEPTH pair: ``--intrinsics`` are the color camera's; with the
    depth camera's flags, the depth is registered into the color image first."""
    from segmentation.core.errors import ConfigError
    from segmentation.depthcamera import load_unregistered_frame, read_depth_camera
    from segmentation.loaders import load_frame
    from service.cli.recording_args import intrinsics_for_image

    intr = intrinsics_for_image(args.intrinsics, color)
    given = [f for f, v in (("--depth-intrinsics", args.depth_intrinsics),
                            ("--depth-to-color", args.depth_to_color)) if v is not None]
    if len(given) == 1:
        missing = "--depth-to-color" if given[0] == "--depth-intrinsics" else "--depth-intrinsics"
        raise ConfigError(f"{given[0]} was given without {missing}; accepted: both (to register "
                          "the depth into the color image) or neither (depth already registered)")
    if not given:
        return load_frame(color, depth, unit=args.depth_unit, intrinsics=intr)
    if Path(args.depth_intrinsics).suffix.lower() not in _INTRINSICS_FILES:
        raise ConfigError(f"--depth-intrinsics: got {args.depth_intrinsics!r}; accepted: a JSON or "
                          "camera_info / OpenCV YAML file (the depth camera's intrinsics, at the "
                          "depth image's size)")
    camera = read_depth_camera(args.depth_intrinsics, args.depth_to_color)
    return load_unregistered_frame(color, depth, unit=args.depth_unit, intrinsics=intr,
                                   depth_camera=camera)
