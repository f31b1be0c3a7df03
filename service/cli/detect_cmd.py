"""``rgbd-detect detect RECORDING --log out.xlsx``: the whole pipeline offline, no network."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from service.cli.recording_args import add_recording_flags, open_from_args

__all__ = ["pipeline_overrides", "register"]


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "detect", help="run the whole pipeline on a recording offline and log it",
        description="Segment, measure, classify and track every frame of a recording (our "
        "folder format, a TUM RGB-D folder, a ROS bag, or synthetic[:SEED[:FRAMES]]) without "
        "any network, with a progress bar; --log writes the experiment log.")
    p.add_argument("recording", metavar="RECORDING")
    p.add_argument("--log", type=Path, default=None, metavar="OUT.xlsx",
                   help="experiment log (.xlsx, .csv or .jsonl); the effective config is saved "
                   "beside it as OUT.xlsx.config.toml")
    p.add_argument("--config", type=Path, default=None, help="service TOML file ([pipeline] is used)")
    p.add_argument("--model", default=None,
                   help="classifier: an ONNX file or a shipped model's name, default (fruit outline "
                   "photos; the default) or tabletop (the generated scenes' objects)")
    p.add_argument("--preset", choices=["rgbd", "seed"], default=None)
    p.add_argument("--tracker", choices=["track", "seed"], default=None,
                   help="tracker mode: track (3D tracking) or seed (the original 5 cm rule)")
    p.add_argument("--as-source", default=None, help="source id to log the frames under")
    p.add_argument("--json", action="store_true", help="print one JSON line of totals at the end")
    add_recording_flags(p)
    p.set_defaults(handler=run)


def pipeline_overrides(args: argparse.Namespace) -> dict[str, Any] | None:
    """The ``[pipeline]`` settings given on the command line (--model, --preset, --tracker),
    as overrides on top of the TOML file; None when there are none."""
    pipe: dict[str, Any] = {}
    if getattr(args, "model", None):
        pipe["classifier"] = {"model": args.model}
    if getattr(args, "preset", None):
        pipe["segment"] = {"preset": args.preset}
    if getattr(args, "tracker", None):
        pipe["tracker"] = {"mode": args.tracker}
    return {"pipeline": pipe} if pipe else None


def run(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from segmentation.core.errors import RgbdDetectError
    from segmentation.core.settings import save_toml, to_mapping
    from service.net.config import load_service_settings
    from service.pipeline import Pipeline
    from service.sinks import open_sink

    settings = load_service_settings(args.config, pipeline_overrides(args))
    rec = open_from_args(args, args.recording)
    pipeline = Pipeline(settings.pipeline)
    effective = {"recording": args.recording, "pipeline": to_mapping(settings.pipeline),
                 "log": to_mapping(settings.log)}
    counts = {"frames_in": 0, "frames_processed": 0, "frames_dropped": 0, "frames_rejected": 0}
    objects: set[tuple[str, int]] = set()
    sink = None
    if args.log:
        save_toml(Path(str(args.log) + ".config.toml"), effective)
        sink = open_sink(args.log, settings=settings.log,
                         run_info={"config": effective, "model": pipeline.model_card})
    try:
        for frame in tqdm(rec.frames(source=args.as_source), total=len(rec), desc="detect",
                          unit="frame"):
            counts["frames_in"] += 1
            try:
                det = pipeline(frame)
            except RgbdDetectError as err:
                counts["frames_rejected"] += 1
                print(f"frame {frame.sequence}: {err}")
                continue
            counts["frames_processed"] += 1
            objects.update((det.source, int(t)) for t in det.track_ids if t >= 0)
            if sink is not None:
                sink.write(det)
    finally:
        if sink is not None:
            sink.close(counts)
    summary = {**counts, "objects": len(objects), "log": str(args.log) if args.log else None}
    print(json.dumps(summary) if args.json else
          f"{counts['frames_processed']} of {counts['frames_in']} frames, {len(objects)} tracked "
          f"objects" + (f"; log: {args.log}" if args.log else ""))
    return 0
