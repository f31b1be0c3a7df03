"""``rgbd-detect calibrate``: camera intrinsics, a two-camera extrinsic, or a camera pose from board images.

Three modes of one command (see docs/calibration.md):

- ``calibrate IMAGES... --board 9x6 --square 0.025 [--out camera.yaml] [--report DIR]``: one
  camera; writes a ROS camera_info YAML and an OpenCV YAML beside it.
- ``calibrate IMAGES... --second IMAGES2... --extrinsic stereo.json``: two cameras jointly from
  simultaneous views (image i of each list); writes the 4x4 ``FIRST_to_SECOND`` extrinsic.
- ``calibrate IMAGE --pose --intrinsics camera.yaml --extrinsic pose.json``: the camera pose from
  one view of a board on the table; writes ``camera_to_world`` (world = board frame, z up).
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from segmentation.calibration.camera_io import Extrinsic, write_camera_files, write_extrinsic
from segmentation.calibration.corners import (
    DEFAULT_SUBPIX_WINDOW,
    Board,
    BoardViews,
    Detector,
    collect_images,
    detect_board,
    larger_board,
    load_gray,
)
from segmentation.calibration.errors import CalibrationError
from segmentation.calibration.mono import (
    DEFAULT_MIN_VIEWS,
    DEFAULT_OUTLIER_FACTOR,
    RADIAL_CHOICES,
    CalibrationOptions,
    CameraCalibration,
    calibrate_camera,
)
from segmentation.calibration.plots import (
    error_chart,
    pose_preview,
    rectified_preview,
    undistort_preview,
    write_png,
)
from segmentation.calibration.pose import Origin, pose_from_image
from segmentation.calibration.stereo import StereoCalibration, StereoOptions, calibrate_stereo
from segmentation.core.errors import ValidationError
from segmentation.core.settings import atomic_write_text
from segmentation.loaders import read_intrinsics

__all__ = ["register", "run"]

DEFAULT_FRAMES = "left,right"
CAMERA_COUNT = 2  # --frames names this many cameras
FLAG_MODE_CONFLICTS = ("second", "same_focal_length", "fix_intrinsics", "second_out")
MAX_SQUARE_M = 1.0
"""Largest --square taken as metres; above it the value is refused as most likely millimetres
(25 for 25 mm). Higher admits giant boards, lower would refuse real large ones."""
MM_PER_M = 1000.0

EXAMPLES = """examples:
  rgbd-detect calibrate 'calib/left*.jpg' --board 9x6 --square 0.025 --out left.yaml --report out/
  rgbd-detect calibrate calib/color/ --second calib/ir/ --board 5x7 --square 0.03 \\
      --frames color,depth --out color.yaml --second-out depth.yaml --extrinsic color_depth.json
  rgbd-detect calibrate table.png --pose --intrinsics color.yaml --board 9x6 --square 0.025 \\
      --extrinsic pose.json
"""


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "calibrate", help="calibrate a camera (or two, or a camera pose) from chessboard images",
        description="Find a chessboard in each image (corners refined to sub-pixel), calibrate the "
        "camera with OpenCV, report RMS and per-view errors and outlier views, and write ROS "
        "camera_info and OpenCV YAML files. With --second, calibrate two cameras jointly; with "
        "--pose, find the camera pose from one view of a board on the table.",
        epilog=EXAMPLES, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("images", nargs="+", metavar="IMAGES", help="image files, folders or glob patterns")
    g = p.add_argument_group("board and corners")
    g.add_argument("--board", required=True, help="inner corners COLSxROWS, e.g. 9x6 (not squares)")
    g.add_argument("--square", required=True, type=float, help="square size in metres, e.g. 0.025")
    g.add_argument("--detector", choices=[d.value for d in Detector], default=Detector.CLASSIC.value,
                   help="classic (findChessboardCorners + cornerSubPix, default) or sb "
                   "(findChessboardCornersSB)")
    g.add_argument("--subpix-window", type=int, default=DEFAULT_SUBPIX_WINDOW, metavar="PX",
                   help=f"cornerSubPix half-window (default {DEFAULT_SUBPIX_WINDOW}, OpenCV's), capped at "
                   "half the corner spacing; 5 suits squares under ~40 px")
    g = p.add_argument_group("camera model and views")
    g.add_argument("--fix-aspect-ratio", action="store_true", help="fx = fy (CALIB_FIX_ASPECT_RATIO)")
    g.add_argument("--zero-tangent", action="store_true", help="no tangential distortion")
    g.add_argument("--fix-principal-point", action="store_true", help="principal point at the image centre")
    g.add_argument("--radial", type=int, choices=RADIAL_CHOICES, default=3,
                   help="radial terms: 2, 3 (default) or 6 (rational model)")
    g.add_argument("--min-views", type=int, default=DEFAULT_MIN_VIEWS,
                   help=f"fewest usable views (default {DEFAULT_MIN_VIEWS})")
    g.add_argument("--outlier-factor", type=float, default=DEFAULT_OUTLIER_FACTOR,
                   help="a view with RMS above this times the median is an outlier "
                   f"(default {DEFAULT_OUTLIER_FACTOR})")
    g.add_argument("--drop-outliers", action="store_true",
                   help="calibrate again without the outlier (and, for two cameras, misaligned) views")
    g = p.add_argument_group("output")
    g.add_argument("--out", type=Path, default=None, metavar="CAMERA.yaml",
                   help="ROS camera_info YAML to write; the OpenCV YAML goes beside it (CAMERA.opencv.yaml)")
    g.add_argument("--camera-name", default=None,
                   help="camera_name in the YAML (default: the --out file stem; two cameras: --frames)")
    g.add_argument("--report", type=Path, default=None, metavar="DIR",
                   help="write the error plot, the undistorted/rectified preview and a JSON summary here")
    g.add_argument("--json", action="store_true", help="print the JSON summary instead of a table")
    g = p.add_argument_group("two cameras (--second)")
    g.add_argument("--second", nargs="+", default=None, metavar="IMAGES2",
                   help="the second camera's images, taken with IMAGES (pair = same position)")
    g.add_argument("--second-out", type=Path, default=None, metavar="CAMERA2.yaml",
                   help="camera_info YAML of the second camera")
    g.add_argument("--frames", default=DEFAULT_FRAMES, metavar="A,B",
                   help=f"frame names of the two cameras (default {DEFAULT_FRAMES}); the extrinsic is A_to_B")
    g.add_argument("--same-focal-length", action="store_true", help="force equal focal lengths")
    g.add_argument("--fix-intrinsics", action="store_true", help="keep each camera's own intrinsics")
    g.add_argument("--extrinsic", type=Path, default=None, metavar="FILE.json",
                   help="write the extrinsic (two cameras: A_to_B; --pose: camera_to_world)")
    g = p.add_argument_group("camera pose (--pose)")
    g.add_argument("--pose", action="store_true", help="camera pose from one image of a board on the table")
    g.add_argument("--intrinsics", type=Path, default=None, help="the camera's intrinsics file (YAML/JSON)")
    g.add_argument("--origin", choices=[o.value for o in Origin], default=Origin.CORNER.value,
                   help="world origin at the first board corner (default) or the board centre")
    p.set_defaults(handler=run)


def _options(args: argparse.Namespace) -> CalibrationOptions:
    return CalibrationOptions(fix_aspect_ratio=args.fix_aspect_ratio, zero_tangent=args.zero_tangent,
                              fix_principal_point=args.fix_principal_point, radial=args.radial,
                              min_views=args.min_views, outlier_factor=args.outlier_factor,
                              drop_outliers=args.drop_outliers)


def _detect(patterns: list[str], board: Board, args: argparse.Namespace, desc: str) -> BoardViews:
    views = detect_board(collect_images(patterns), board, detector=Detector(args.detector),
                         subpix_window=args.subpix_window, progress=None, desc=desc)
    _check_whole_board(views.names, board, args)
    return views


def _check_whole_board(images: Sequence[str | Path], board: Board,
                       args: argparse.Namespace) -> None:
    """A :class:`CalibrationError` when the images show a larger board than ``--board``: a
    board one corner short is found as a part of the real one and calibrates silently."""
    larger = larger_board(images, board, detector=Detector(args.detector))
    if larger is not None:
        real, image = larger
        raise CalibrationError(f"--board {board.label}", f"a board of at least {real.label} inner "
                               f"corners in {_short(image)}, of which {board.label} is a part",
                               f"the board's own inner corners, e.g. --board {real.label} (count "
                               "the corners where four squares meet, not the squares)")


def _square_m(square: float) -> float:
    """``--square`` in metres, refused when it is most likely millimetres."""
    if square > MAX_SQUARE_M:
        raise ValidationError("--square", f"{square:g} (metres: squares of {square:g} m)",
                              f"the square side in metres, e.g. --square {square / MM_PER_M:g} "
                              f"for {square:g} mm squares")
    return square


def _short(name: str) -> str:
    return Path(name).name


def _print_camera(title: str, cam: CameraCalibration, views: BoardViews) -> None:
    w, h = cam.image_size
    print(f"{title}: {len(cam.names)} views of {len(views) + len(views.missing)} images "
          f"(board {cam.board.label}, square {cam.board.square_m} m), {w}x{h}")
    print(f"  fx {cam.fx:.3f}  fy {cam.fy:.3f}  cx {cam.cx:.3f}  cy {cam.cy:.3f} px")
    print("  distortion " + " ".join(f"{d:.6f}" for d in cam.distortion))
    print(f"  RMS {cam.rms_px:.4f} px; outlier threshold {cam.outlier_threshold_px:.3f} px")
    print("  view  rms_px  image")
    for i, (name, err) in enumerate(zip(cam.names, cam.per_view_rms_px, strict=True)):
        print(f"  {i:4d}  {err:6.3f}  {_short(name)}{'   OUTLIER' if i in cam.outliers else ''}")
    for name in views.missing:
        print(f"     -       -  {_short(name)}   board not found")
    if cam.dropped:
        print("  dropped as outliers: " + ", ".join(_short(n) for n in cam.dropped))
    if cam.outliers:
        names = ", ".join(_short(cam.names[i]) for i in cam.outliers)
        print(f"  {len(cam.outliers)} outlier view(s): {names}"
              + ("" if cam.dropped else " (--drop-outliers calibrates without them)"))


def _write_json(path: Path, data: dict[str, Any]) -> Path:
    atomic_write_text(path, json.dumps(data, indent=2) + "\n")
    return path


def _run_mono(args: argparse.Namespace, board: Board) -> int:
    views = _detect(args.images, board, args, "corners")
    cam = calibrate_camera(views, options=_options(args))
    written: list[Path] = []
    if args.out is not None:
        written += write_camera_files(args.out, cam, camera_name=args.camera_name or args.out.stem)
    summary = {"mode": "camera", **cam.summary(), "missing": list(views.missing)}
    if args.report is not None:
        first = cam.names[0]
        corners = views.corners[views.names.index(first)]
        written += [
            write_png(args.report / "reprojection_errors.png",
                      error_chart(cam.per_view_rms_px, outliers=cam.outliers, rms_px=cam.rms_px,
                                  threshold_px=cam.outlier_threshold_px)),
            write_png(args.report / "undistorted.png", undistort_preview(load_gray(first), cam, corners)),
            _write_json(args.report / "calibration.json", summary)]
    if args.json:
        print(json.dumps({**summary, "written": [str(p) for p in written]}, indent=2))
    else:
        _print_camera("camera", cam, views)
        for p in written:
            print(f"wrote {p}")
    return 0


def _frames(text: str) -> tuple[str, str]:
    parts = [t.strip() for t in text.split(",")]
    if len(parts) != CAMERA_COUNT or parts[0] == parts[1]:
        raise ValidationError("--frames", repr(text), "two different frame names A,B (e.g. color,ir)")
    Extrinsic(source=parts[0], target=parts[1], matrix=np.eye(4))  # validates the names
    return parts[0], parts[1]


def _print_stereo(st: StereoCalibration) -> None:
    a, b = st.frames
    print(f"{a} + {b}: {len(st.pairs)} pairs, joint RMS {st.rms_px:.4f} px, baseline {st.baseline_m:.4f} m")
    for name, cam in ((a, st.first), (b, st.second)):
        print(f"  {name:8s} fx {cam.fx:.3f}  fy {cam.fy:.3f}  cx {cam.cx:.3f}  cy {cam.cy:.3f} px")
    print(f"  {a}_to_{b}: T " + " ".join(f"{v:+.5f}" for v in st.translation) + " m")
    print(f"  pair  rms_{a}  rms_{b}  row_err_px  images")
    for i, (pair, err, row) in enumerate(zip(st.pairs, st.per_view_rms_px, st.row_error_px, strict=True)):
        flags = ("   OUTLIER" if i in st.outliers else "") + ("   MISALIGNED" if i in st.misaligned else "")
        print(f"  {i:4d}  {err[0]:7.3f}  {err[1]:7.3f}  {row:10.3f}  "
              f"{_short(pair[0])} {_short(pair[1])}{flags}")
    print(f"  rectified rows: worst {st.row_error_px.max():.3f} px (tolerance {st.row_tolerance_px} px)")
    if st.dropped:
        print("  dropped pairs: " + ", ".join(f"{_short(x)}/{_short(y)}" for x, y in st.dropped))
    if st.misaligned and not st.dropped:
        print(f"  {len(st.misaligned)} misaligned pair(s) (--drop-outliers calibrates without them)")


def _run_stereo(args: argparse.Namespace, board: Board) -> int:
    frames = _frames(args.frames)
    v1 = _detect(args.images, board, args, f"corners {frames[0]}")
    v2 = _detect(args.second, board, args, f"corners {frames[1]}")
    st = calibrate_stereo(v1, v2, frames=frames, options=_options(args),
                          stereo=StereoOptions(same_focal_length=args.same_focal_length,
                                               fix_intrinsics=args.fix_intrinsics))
    rect = st.rectification
    written: list[Path] = []
    for path, cam, r, proj, name in ((args.out, st.first, rect.r1, rect.p1, frames[0]),
                                     (args.second_out, st.second, rect.r2, rect.p2, frames[1])):
        if path is not None:
            written += write_camera_files(path, cam, camera_name=name, rectification=r, projection=proj)
    if args.extrinsic is not None:
        written.append(write_extrinsic(args.extrinsic, Extrinsic(
            source=frames[0], target=frames[1], matrix=st.first_to_second, metadata={
                "rms_px": st.rms_px, "baseline_m": st.baseline_m, "pairs": len(st.pairs),
                "max_row_error_px": float(st.row_error_px.max()), "board": board.label,
                "square_m": board.square_m})))
    summary = {"mode": "stereo", **st.summary()}
    if args.report is not None:
        written += [
            write_png(args.report / "reprojection_errors.png",
                      error_chart(st.per_view_rms_px, outliers=st.outliers, rms_px=st.rms_px,
                                  threshold_px=st.outlier_threshold_px, series=frames,
                                  title="reprojection error per pair")),
            write_png(args.report / "rectified.png", rectified_preview(
                load_gray(st.pairs[0][0]), load_gray(st.pairs[0][1]), st)),
            _write_json(args.report / "stereo.json", summary)]
    if args.json:
        print(json.dumps({**summary, "written": [str(p) for p in written]}, indent=2))
    else:
        _print_stereo(st)
        for p in written:
            print(f"wrote {p}")
    return 0


def _run_pose(args: argparse.Namespace, board: Board) -> int:
    if args.intrinsics is None:
        raise ValidationError("--pose", "no --intrinsics",
                              "--intrinsics CAMERA.yaml (the camera's calibration)")
    paths = collect_images(args.images)
    if len(paths) != 1:
        raise ValidationError("--pose images", f"{len(paths)} images", "exactly one image of the board")
    _check_whole_board(paths, board, args)
    gray = load_gray(paths[0])
    intr = read_intrinsics(args.intrinsics, width=gray.shape[1], height=gray.shape[0])
    pose = pose_from_image(paths[0], intr, board, detector=Detector(args.detector),
                           subpix_window=args.subpix_window, origin=Origin(args.origin))
    written: list[Path] = []
    if args.extrinsic is not None:
        written.append(write_extrinsic(args.extrinsic, pose.extrinsic()))
    summary = {"mode": "pose", "camera_to_world": pose.camera_to_world.tolist(), "rms_px": pose.rms_px,
               "camera_position_m": pose.camera_position_m.tolist(), "image": pose.image,
               "board": board.label, "square_m": board.square_m, "origin": pose.origin.value}
    if args.report is not None:
        written += [write_png(args.report / "pose.png", pose_preview(gray, pose, intr)),
                    _write_json(args.report / "pose.json", summary)]
    if args.json:
        print(json.dumps({**summary, "written": [str(p) for p in written]}, indent=2))
    else:
        print(f"pose of {_short(pose.image)} (board {board.label}, square {board.square_m} m): "
              f"RMS {pose.rms_px:.3f} px")
        print("  camera_to_world (world = board, z up):")
        for row in pose.camera_to_world:
            print("    " + " ".join(f"{v:+.6f}" for v in row))
        print("  camera at " + " ".join(f"{v:+.4f}" for v in pose.camera_position_m) + " m (world)")
        for p in written:
            print(f"wrote {p}")
    return 0


def run(args: argparse.Namespace) -> int:
    """The ``calibrate`` handler: one camera, two cameras (--second) or a pose (--pose)."""
    board = Board.parse(args.board, square_m=_square_m(args.square))
    if args.pose:
        used = [f"--{n.replace('_', '-')}" for n in FLAG_MODE_CONFLICTS if getattr(args, n)]
        if used or args.out is not None:
            raise ValidationError("--pose", " ".join(used + (["--out"] if args.out else [])),
                                  "--pose with one image, --intrinsics and optionally --extrinsic/--report")
        return _run_pose(args, board)
    if args.second is not None:
        return _run_stereo(args, board)
    for name in (*FLAG_MODE_CONFLICTS[1:], "extrinsic", "intrinsics"):
        if getattr(args, name):
            raise ValidationError(f"--{name.replace('_', '-')}", "given without --second or --pose",
                                  "this option with --second (two cameras) or --pose")
    return _run_mono(args, board)
