"""``rgbd-detect segment``: segmentation and measurement of one color + depth pair."""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

import cv2

from segmentation.annotate import annotate, encode_png
from segmentation.core.errors import ConfigError
from segmentation.core.settings import atomic_write_bytes, from_mapping, load_toml, save_toml, to_mapping
from segmentation.debugviews import stage_pictures
from segmentation.frame import Frame
from segmentation.measure import Measurements, MeasureSettings, measure
from segmentation.regions import Regions
from segmentation.segment import Preset, SegmentSettings, segment
from segmentation.settings_doc import commented_toml
from service.cli.pair_args import add_pair_flags, load_pair
from service.units_check import depth_unit_warning

__all__ = ["example_config", "regions_json", "register"]


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "segment", help="segment one color + depth pair and measure each object",
        description="Run segmentation and 3D measurement on one registered color + depth pair. "
        "Prints a table, or one JSON object with --json. A depth image in its own camera's "
        "view is registered first when --depth-intrinsics and --depth-to-color are given.",
    )
    p.add_argument("--color", required=True, type=Path, help="color image (PNG/JPEG/PPM)")
    p.add_argument("--depth", required=True, type=Path,
                   help="depth image registered to color (16-bit PNG/PGM, or .npy metres), or "
                   "unregistered with --depth-intrinsics and --depth-to-color")
    p.add_argument("--intrinsics", required=True,
                   help="the color camera's FX,FY,CX,CY in pixels, or a JSON / camera_info YAML file")
    p.add_argument("--depth-unit", default="mm",
                   choices=["mm", "m", "tum", "nyu", "sun"],
                   help="raw depth encoding: mm (uint16 millimetres), m (float metres), "
                   "tum (value/5000), nyu (raw Kinect disparity), sun (SUN3D bit-rotated mm); "
                   "default mm")
    p.add_argument("--preset", choices=[x.value for x in Preset], default=None,
                   help="rgbd (depth-aware, default) or seed (the original color-only pipeline)")
    p.add_argument("--config", type=Path, default=None,
                   help="TOML file with [segment] and [measure] tables (every setting: "
                   "docs/segmentation.example.toml)")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    p.add_argument("--annotate", type=Path, default=None, metavar="OUT.png",
                   help="write the color image with boxes and distances; the effective config is "
                   "saved beside it as OUT.config.toml")
    p.add_argument("--debug", type=Path, default=None, metavar="DIR",
                   help="write a picture of every stage (support surfaces, 3D components, "
                   "foreground, markers, pieces, final labels) and the effective config into DIR: "
                   "see why an object was missed and which setting to change (docs/segmentation.md)")
    add_pair_flags(p)
    p.set_defaults(handler=run)


def load_settings(config: Path | None, preset: str | None) -> tuple[SegmentSettings, MeasureSettings]:
    """Settings from an optional TOML file ([segment], [measure]) with the CLI preset on top."""
    data: dict[str, Any] = load_toml(config) if config else {}
    unknown = sorted(set(data) - {"segment", "measure"})
    if unknown:
        raise ConfigError(f"{config}: unknown table [{unknown[0]}]; accepted: [segment], [measure]")
    seg_data = dict(data.get("segment", {}))
    if preset is not None:
        seg_data["preset"] = preset
    seg = from_mapping(SegmentSettings, seg_data, prefix="segment.")
    mea = from_mapping(MeasureSettings, dict(data.get("measure", {})), prefix="measure.")
    return seg, mea


def example_config() -> str:
    """Every setting of ``segment --config`` with its default and its docstring, as TOML
    (docs/segmentation.example.toml)."""
    sub = ("rgbd", "rgbd.plane", "rgbd.supports", "rgbd.objects", "rgbd.objects.resting", "rgbd.color",
           "seed")
    seg = commented_toml(SegmentSettings(),
                         tables={"": "segment", **{p: f"segment.{p}" for p in sub}})
    mea = commented_toml(MeasureSettings(), tables={"": "measure"})
    return ("# Every setting of `rgbd-detect segment --config FILE` with its default and its "
            "trade-off\n# (docs/segmentation.md); generated from the settings' own docstrings.\n\n"
            + seg + "\n" + mea)


def _round(v: float, nd: int = 4) -> float | None:
    return None if math.isnan(v) else round(float(v), nd)


def regions_json(regions: Regions, m: Measurements) -> dict[str, Any]:
    """The documented JSON form: {"regions": [{box, square, area_px, valid_depth, distance_m,
    z_m, xyz_m}, ...]}."""
    out = []
    for i in range(len(regions)):
        xyz = m.xyz_m[i]
        out.append({
            "box": [int(v) for v in regions.boxes[i]],
            "square": [int(v) for v in regions.squares[i]],
            "area_px": int(regions.areas[i]),
            "valid_depth": round(float(regions.valid_depth[i]), 4),
            "distance_m": _round(m.distance_m[i]),
            "z_m": _round(m.depth_m[i]),
            "xyz_m": None if math.isnan(xyz[0]) else [round(float(v), 4) for v in xyz],
        })
    return {"regions": out}


def write_stage_pictures(folder: Path, frame: Frame, regions: Regions, stages: dict[str, Any],
                         config: dict[str, Any]) -> list[Path]:
    """The stage pictures of one frame as PNG files in ``folder`` (made if missing), with the
    effective config beside them; returns the files written."""
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise ConfigError(f"--debug {folder}: cannot create the folder ({err})") from err
    written = []
    for name, img in stage_pictures(frame, regions, stages).items():
        path = folder / f"{name}.png"
        data = encode_png(img)
        if data is None:
            raise ConfigError(f"--debug {folder}: OpenCV cannot encode the {name} picture")
        atomic_write_bytes(path, data)
        written.append(path)
    save_toml(folder / "config.toml", config)
    return written


def distance_text(d: float) -> str:
    return "no depth" if math.isnan(d) else f"{d:.2f} m"


def run(args: argparse.Namespace) -> int:
    seg_s, mea_s = load_settings(args.config, args.preset)
    frame: Frame = load_pair(args, args.color, args.depth)
    warning = depth_unit_warning(frame.depth, unit=args.depth_unit, command="segment",
                                 where=f"depth {args.depth}",
                                 fix=lambda u: f"try --depth-unit {u}" if u else "check --depth-unit")
    if warning:
        print(warning, file=sys.stderr)
    stages: dict[str, Any] | None = {} if args.debug is not None else None
    regions = segment(frame, settings=seg_s, debug=stages)
    m = measure(frame, regions, settings=mea_s)
    if args.debug is not None and stages is not None:
        write_stage_pictures(args.debug, frame, regions, stages,
                             {"segment": to_mapping(seg_s), "measure": to_mapping(mea_s)})
    result = regions_json(regions, m)
    if args.annotate is not None:
        texts = [f"#{i} {distance_text(d)}" for i, d in enumerate(m.distance_m)]
        img = annotate(frame.bgr(), regions.boxes, texts=texts, labels=regions.labels)
        ok, buf = cv2.imencode(args.annotate.suffix or ".png", img)
        if not ok:
            raise ConfigError(f"--annotate {args.annotate}: cannot encode that image type")
        atomic_write_bytes(args.annotate, buf.tobytes())
        save_toml(args.annotate.with_suffix(".config.toml"),
                  {"segment": to_mapping(seg_s), "measure": to_mapping(mea_s)})
    if args.json:
        print(json.dumps(result))
    else:
        print(f"{len(regions)} regions ({seg_s.preset.value} preset)")
        print(f"{'#':>3} {'box x,y,w,h':>20} {'area':>7} {'valid':>6} {'dist m':>7} {'z m':>6}")
        for i, r in enumerate(result["regions"]):
            box = ",".join(str(v) for v in r["box"])
            dist = "-" if r["distance_m"] is None else f"{r['distance_m']:.3f}"
            z = "-" if r["z_m"] is None else f"{r['z_m']:.3f}"
            print(f"{i:>3} {box:>20} {r['area_px']:>7} {r['valid_depth']:>6.2f} {dist:>7} {z:>6}")
    return 0
