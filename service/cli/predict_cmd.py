"""``rgbd-detect predict SOURCE``: detections on anything, as pictures, a JSON-lines file and a
workbook in a new ``runs/predict-N/`` folder (no network, no server).

SOURCE is a color + depth pair (two image files, with ``--intrinsics``), a frame folder
(color.png, depth.png, intrinsics.json), our recording folder, a TUM RGB-D folder, a ROS 1 or
ROS 2 bag, or ``synthetic[:SEED[:FRAMES]]``.  Each frame runs the whole pipeline (segment,
measure, classify, track); the run folder gets one annotated picture per frame (or every
``--show-every``-th, or none with ``--no-pictures``) under ``frames/``, ``detections.jsonl``,
``detections.xlsx``, ``summary.json`` and the effective ``config.toml``.
"""

from __future__ import annotations

import argparse
import json
import re
import statistics
import sys
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from service.cli.pair_args import add_pair_flags
from service.cli.recording_args import add_recording_flags, open_from_args

__all__ = ["next_run_dir", "register"]

_IMAGE_SUFFIXES = {".png", ".jpg", ".jpeg", ".ppm", ".pgm", ".npy", ".tif", ".tiff"}
_RUN_NAME = re.compile(r"^predict-(\d+)$")
_JPEG_QUALITY = 90  # annotated pictures: sharp text at a tenth of a PNG's size


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "predict", help="detect objects in images, a folder or a recording and save pictures",
        description="Run the whole pipeline (segment, measure, classify, track) on SOURCE and "
        "write annotated pictures (track id, class and score, distance, static/dynamic), "
        "detections.jsonl, a workbook, a summary and the effective config into a new "
        "runs/predict-N/ folder (or --out). SOURCE: COLOR DEPTH (two image files, with "
        "--intrinsics), a frame folder (color.png, depth.png, intrinsics.json), a recording "
        "folder, a TUM RGB-D folder, a ROS bag, or synthetic[:SEED[:FRAMES]].")
    p.add_argument("source", nargs="+", metavar="SOURCE")
    p.add_argument("--out", type=Path, default=None, metavar="DIR",
                   help="run folder (default: the next free runs/predict-N)")
    p.add_argument("--model", default=None,
                   help="classifier: an ONNX file or a shipped model's name (default, tabletop)")
    p.add_argument("--config", type=Path, default=None, help="service TOML file ([pipeline] is used)")
    p.add_argument("--preset", choices=["rgbd", "seed"], default=None)
    p.add_argument("--show-every", type=int, default=1, metavar="N",
                   help="write the annotated picture of every N-th frame (default 1: all)")
    p.add_argument("--no-pictures", action="store_true", help="write no pictures (long recordings)")
    p.add_argument("--depth-unit", default="mm", choices=["mm", "m", "tum", "nyu", "sun"],
                   help="COLOR DEPTH pairs: the raw depth encoding (default mm)")
    p.add_argument("--as-source", default=None, help="source id of the frames")
    p.add_argument("--json", action="store_true", help="print the summary as one JSON line")
    add_recording_flags(p)
    add_pair_flags(p)
    p.set_defaults(handler=run)


def next_run_dir(root: Path) -> Path:
    """``root/predict-N`` with N one past the highest taken (1 for the first)."""
    taken = [int(m.group(1)) for d in (root.iterdir() if root.is_dir() else ())
             if (m := _RUN_NAME.match(d.name))]
    return root / f"predict-{max(taken, default=0) + 1}"


@dataclass
class _Tally:
    """What the run saw, for the summary."""

    frames: int = 0
    rejected: int = 0
    detections: int = 0
    pictures: int = 0
    total_ms: list[float] = field(default_factory=list)
    track_class: dict[int, Counter[str]] = field(default_factory=dict)
    track_state: dict[int, str] = field(default_factory=dict)
    track_distance: dict[int, float] = field(default_factory=dict)


def _frames(args: argparse.Namespace) -> tuple[Iterator[Any], int, str]:
    """The frames of SOURCE, their number and a name for the summary."""
    from segmentation.core.errors import ConfigError

    src = args.source
    if len(src) == 2 and all(Path(s).suffix.lower() in _IMAGE_SUFFIXES for s in src):
        if not args.intrinsics:
            raise ConfigError("predict COLOR DEPTH: --intrinsics is required (FX,FY,CX,CY in pixels, "
                              "or a JSON / camera_info YAML file)")
        return iter([_pair(args, Path(src[0]), Path(src[1]))]), 1, f"{src[0]} + {src[1]}"
    if len(src) != 1:
        raise ConfigError(f"predict: SOURCE is one recording or a COLOR DEPTH pair of image files; "
                          f"got {len(src)} arguments: {' '.join(src)}")
    rec = open_from_args(args, src[0])
    return rec.frames(source=args.as_source), len(rec), rec.name


def _pair(args: argparse.Namespace, color: Path, depth: Path) -> Any:
    import dataclasses

    from service.cli.pair_args import load_pair

    frame = load_pair(args, color, depth)
    return dataclasses.replace(frame, source=args.as_source) if args.as_source else frame


def run(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from segmentation.core.errors import ConfigError, RgbdDetectError
    from segmentation.core.settings import atomic_write_text, save_toml, to_mapping
    from service.cli.detect_cmd import pipeline_overrides
    from service.net.config import load_service_settings
    from service.pipeline import Pipeline
    from service.sinks import open_sink

    if args.show_every < 1:
        raise ConfigError(f"--show-every {args.show_every}: accepted: an integer >= 1")
    settings = load_service_settings(args.config, pipeline_overrides(args))
    frames, n_frames, name = _frames(args)
    out = args.out if args.out is not None else next_run_dir(Path("runs"))
    try:
        (out / "frames").mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise ConfigError(f"--out {out}: cannot create the folder ({err})") from err
    pipeline = Pipeline(settings.pipeline)
    effective = {"source": " ".join(args.source), "pipeline": to_mapping(settings.pipeline),
                 "log": to_mapping(settings.log)}
    if args.depth_to_color is not None:  # the pair's depth was registered with these files
        effective["registration"] = {"depth_intrinsics": str(args.depth_intrinsics),
                                     "depth_to_color": str(args.depth_to_color)}
    save_toml(out / "config.toml", effective)
    run_info = {"config": effective, "model": pipeline.model_card}
    sinks = [open_sink(out / "detections.jsonl", settings=settings.log, run_info=run_info),
             open_sink(out / "detections.xlsx", settings=settings.log, run_info=run_info)]
    tally = _Tally()
    try:
        for frame in tqdm(frames, total=n_frames, desc="predict", unit="frame", file=sys.stderr):
            try:
                det = pipeline(frame)
            except RgbdDetectError as err:
                tally.rejected += 1
                print(f"frame {frame.sequence}: {err}", file=sys.stderr)
                continue
            _count(tally, det)
            for sink in sinks:
                sink.write(det)
            if not args.no_pictures and (tally.frames - 1) % args.show_every == 0:
                _picture(out, frame, det)
                tally.pictures += 1
    finally:
        totals = {"frames_in": tally.frames + tally.rejected, "frames_processed": tally.frames,
                  "frames_dropped": 0, "frames_rejected": tally.rejected}
        for sink in sinks:
            sink.close(totals)
    summary = _summary(tally, name, out)
    atomic_write_text(out / "summary.json", json.dumps(summary, indent=2) + "\n")
    _print_summary(summary, as_json=args.json)
    return 0 if tally.frames else 1


def _count(tally: _Tally, det: Any) -> None:
    tally.frames += 1
    tally.detections += len(det)
    tally.total_ms.append(float(det.timings_ms.get("total", 0.0)))
    for tid, cls, state, dist in zip(det.track_ids.tolist(), det.class_names, det.states,
                                     det.distances.tolist(), strict=True):
        if tid < 0:
            continue
        tally.track_class.setdefault(tid, Counter())[cls] += 1
        tally.track_state[tid] = state
        tally.track_distance[tid] = dist


def _picture(out: Path, frame: Any, det: Any) -> None:
    from segmentation.annotate import encode_jpeg
    from segmentation.core.errors import ConfigError
    from segmentation.core.settings import atomic_write_bytes
    from service.pictures import detection_picture

    img = detection_picture(frame.bgr(), det)
    data = encode_jpeg(img, quality=_JPEG_QUALITY)
    if data is None:
        raise ConfigError(f"{out}: OpenCV cannot encode the annotated picture of frame {frame.sequence}")
    atomic_write_bytes(out / "frames" / f"{frame.sequence:06d}.jpg", data)


def _summary(tally: _Tally, name: str, out: Path) -> dict[str, Any]:
    tracks = []
    for tid in sorted(tally.track_class):
        cls, seen = tally.track_class[tid].most_common(1)[0]
        dist = tally.track_distance[tid]
        tracks.append({"id": tid, "class": cls, "frames": sum(tally.track_class[tid].values()),
                       "class_share": round(seen / sum(tally.track_class[tid].values()), 3),
                       "state": tally.track_state[tid],
                       "last_distance_m": None if dist != dist else round(dist, 3)})
    return {
        "source": name, "out": str(out), "frames": tally.frames, "rejected": tally.rejected,
        "detections": tally.detections, "tracks": len(tracks), "pictures": tally.pictures,
        "median_ms": round(statistics.median(tally.total_ms), 2) if tally.total_ms else None,
        "classes": dict(Counter(t["class"] for t in tracks).most_common()),
        "files": {"pictures": str(out / "frames"), "detections": str(out / "detections.jsonl"),
                  "workbook": str(out / "detections.xlsx"), "config": str(out / "config.toml")},
        "objects": tracks,
    }


def _print_summary(s: dict[str, Any], *, as_json: bool) -> None:
    if as_json:
        print(json.dumps(s))
        return
    print(f"{s['source']}: {s['frames']} frames ({s['rejected']} rejected), {s['detections']} "
          f"detections, {s['tracks']} tracked objects, median {s['median_ms']} ms a frame")
    if s["objects"]:
        print(f"{'id':>4}  {'class':<14} {'frames':>6} {'state':<8} {'last distance':>13}")
        for t in s["objects"]:
            d = "-" if t["last_distance_m"] is None else f"{t['last_distance_m']:.2f} m"
            print(f"{t['id']:>4}  {t['class']:<14} {t['frames']:>6} {t['state']:<8} {d:>13}")
    print(f"wrote {s['out']}/: frames/*.jpg ({s['pictures']}), detections.jsonl, "
          "detections.xlsx, summary.json, config.toml")
