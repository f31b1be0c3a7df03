"""``rgbd-detect demo``: the whole offline pipeline on an embedded, generated tabletop sequence.

No camera, no server, no network: a seeded synthetic RGB-D sequence (real fruit outlines,
boxes and cans on a table, some moving) is segmented, measured and, when the shipped model
is present, classified.  Annotated frames, a depth picture, a summary JSON and the
effective config land under ``--out`` (default ``runs/demo-<time>``).
"""

from __future__ import annotations

import argparse
import json
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from tqdm import tqdm

from segmentation.annotate import annotate, colorize_depth
from segmentation.errors import ConfigError
from segmentation.evaluate import SegmentationScore, score_frame
from segmentation.measure import MeasureSettings, measure
from segmentation.segment import Segmenter, SegmentSettings
from segmentation.settings import atomic_write_bytes, atomic_write_text, save_toml, to_mapping
from segmentation.synthetic import SceneConfig, generate_sequence

__all__ = ["register"]


@dataclass(frozen=True, slots=True, kw_only=True)
class DemoSettings:
    """What the demo generates."""

    seed: int = 4
    """Scene seed; every seed is a different, reproducible table."""
    frames: int = 30
    """Frames in the sequence (15 fps); more shows more motion and takes longer."""
    width: int = 640
    """Image width (height follows 4:3)."""


_DEFAULTS = DemoSettings()


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "demo", help="run the pipeline on an embedded generated scene (no camera, no server)",
        description="Generate a seeded tabletop RGB-D sequence, segment, measure and classify "
        "every frame, print a summary table and write annotated frames under --out.",
    )
    p.add_argument("--out", type=Path, default=None,
                   help="output folder (default runs/demo-YYYYmmdd-HHMMSS)")
    p.add_argument("--seed", type=int, default=_DEFAULTS.seed, help="scene seed (default 4)")
    p.add_argument("--frames", type=int, default=_DEFAULTS.frames,
                   help="frames to generate (default 30)")
    p.add_argument("--width", type=int, default=_DEFAULTS.width, choices=[320, 640, 1280, 1920],
                   help="image width (default 640)")
    p.set_defaults(handler=run)


def _classifier() -> Any | None:
    """The shipped classifier, or None when no model is shipped yet."""
    from models.classifier import DEFAULT_MODEL, Classifier

    return Classifier.default() if DEFAULT_MODEL.exists() else None


def _fmt(v: float, unit: str = "m") -> str:
    return "-" if math.isnan(v) else f"{v:.3f} {unit}"


def run(args: argparse.Namespace) -> int:
    demo = DemoSettings(seed=args.seed, frames=args.frames, width=args.width)
    if demo.frames < 1:
        raise ConfigError(f"--frames: got {demo.frames}; accepted: an integer >= 1")
    out = args.out or Path("runs") / time.strftime("demo-%Y%m%d-%H%M%S")
    (out / "frames").mkdir(parents=True, exist_ok=True)
    scene = SceneConfig(width=demo.width, height=demo.width * 3 // 4, n_frames=demo.frames,
                        n_objects=(4, 6), moving_fraction=0.4)
    seg_s, mea_s = SegmentSettings(), MeasureSettings()
    save_toml(out / "config.toml", {"demo": to_mapping(demo), "scene": to_mapping(scene),
                                    "segment": to_mapping(seg_s), "measure": to_mapping(mea_s)})
    segmenter = Segmenter(seg_s)
    clf = _classifier()
    score = SegmentationScore()
    rows: list[dict[str, Any]] = []
    t0 = time.perf_counter()
    for frame, truth in tqdm(generate_sequence(scene, seed=demo.seed), total=demo.frames,
                             desc="demo", unit="frame"):
        regions = segmenter(frame)
        m = measure(frame, regions, settings=mea_s)
        fs = score_frame(regions.labels, len(regions), truth.labels, len(truth.ids),
                         pred_distance=m.distance_m, truth_distance=truth.surface_distance)
        score.add(fs)
        names = ["object"] * len(regions)
        if clf is not None and len(regions):
            c = clf.classify(regions.crops(frame.bgr()))
            names = [f"{lab} {conf:.0%}" for lab, conf in zip(c.labels, c.confidences, strict=True)]
        texts = [f"{n} {_fmt(d)}" for n, d in zip(names, m.distance_m, strict=True)]
        img = annotate(frame.bgr(), regions.boxes, texts=texts, labels=regions.labels)
        ok, buf = cv2.imencode(".png", img)
        if ok:
            atomic_write_bytes(out / "frames" / f"{frame.sequence:06d}.png", buf.tobytes())
        truth_of = dict(zip(fs.matched_pred.tolist(), fs.matched_truth.tolist(), strict=True))
        rows = []
        for i in range(len(regions)):
            j = truth_of.get(i)
            rows.append({
                "region": i, "class": names[i], "distance_m": float(m.distance_m[i]),
                "truth_class": truth.classes[j] if j is not None else "(none)",
                "truth_distance_m": float(truth.surface_distance[j]) if j is not None else math.nan,
                "moving": bool(truth.moving[j]) if j is not None else False,
            })
        last = (frame, m)
    elapsed = time.perf_counter() - t0
    frame, m = last
    ok, buf = cv2.imencode(".png", colorize_depth(frame.depth))
    if ok:
        atomic_write_bytes(out / "depth_last.png", buf.tobytes())
    summary = {"frames": demo.frames, "seconds": elapsed, **score.summary(),
               "classifier": "shipped model" if clf is not None else "none (no model shipped)",
               "last_frame": rows}
    atomic_write_text(out / "summary.json", json.dumps(summary, indent=2, allow_nan=True) + "\n")
    print(f"\nlast frame ({frame.shape[1]}x{frame.shape[0]}): {len(rows)} objects")
    print(f"{'#':>2}  {'class':<22} {'distance':>10}  {'truth class':<14} {'truth dist':>10}  moving")
    for r in rows:
        print(f"{r['region']:>2}  {r['class']:<22} {_fmt(r['distance_m']):>10}  {r['truth_class']:<14} "
              f"{_fmt(r['truth_distance_m']):>10}  {'yes' if r['moving'] else 'no'}")
    s = score.summary()
    print(f"\n{demo.frames} frames in {elapsed:.1f} s ({demo.frames / elapsed:.1f} frames/s); "
          f"recall {s['recall']:.1%} at mask IoU >= 0.5, false positives {s['false_positive_rate']:.1%}, "
          f"distance error median {s['distance_error_median_m'] * 1000:.1f} mm, "
          f"p95 {s['distance_error_p95_m'] * 1000:.1f} mm")
    print(f"wrote {out}/frames/*.png, depth_last.png, summary.json, config.toml")
    return 0 if np.isfinite(s["recall"]) else 1
