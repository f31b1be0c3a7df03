"""``rgbd-detect demo``: the whole service on an embedded, generated tabletop sequence.

No camera, no other server, no network: in one process the detection service starts on a
loopback Zenoh endpoint (multicast off) with the shipped tabletop model (the fruit model of
``models/default`` knows outline drawings, not scene crops), a client session replays
a seeded synthetic RGB-D sequence (fruit outlines, boxes and cans on a table, some moving)
at 15 fps and collects the detections.  A summary table is printed; annotated frames, the
experiment workbook (run.xlsx), a depth picture, a summary JSON and the effective config
land under ``--out`` (default ``runs/demo-<time>``).
"""

from __future__ import annotations

import argparse
import json
import math
import socket
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from tqdm import tqdm

from segmentation.annotate import colorize_depth, encode_png
from segmentation.core.errors import ConfigError
from segmentation.core.settings import (
    atomic_write_bytes,
    atomic_write_text,
    make_dirs,
    save_toml,
    to_mapping,
)
from segmentation.evaluate import SegmentationScore, score_frame
from segmentation.frame import Frame
from segmentation.synthetic import GroundTruth, SceneConfig, generate_sequence
from service.detections import Detections
from service.pictures import detection_picture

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
    p.add_argument("--model", default="tabletop",
                   help="classifier: an ONNX file or a shipped model's name (default: tabletop, "
                   "trained on crops of generated scenes; see models/tabletop/MODEL_CARD.md)")
    p.set_defaults(handler=run)


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def _fmt(v: float, unit: str = "m") -> str:
    return "-" if math.isnan(v) else f"{v:.3f} {unit}"


def run(args: argparse.Namespace) -> int:
    from service.allocator import keep_freed_blocks
    from service.net.client import open_session, subscribe_detections, wait_for
    from service.net.config import ServiceSettings, ZenohSettings
    from service.net.node import DetectionService

    demo = DemoSettings(seed=args.seed, frames=args.frames, width=args.width)
    if demo.frames < 1:
        raise ConfigError(f"--frames: got {demo.frames}; accepted: an integer >= 1")
    out = args.out or Path("runs") / time.strftime("demo-%Y%m%d-%H%M%S")
    make_dirs(out / "frames")
    scene = SceneConfig(width=demo.width, height=demo.width * 3 // 4, n_frames=demo.frames,
                        n_objects=(4, 6), moving_fraction=0.4)
    from models.classifier import ClassifierSettings
    from service.net.publisher import FramePublisher
    from service.pipeline import Pipeline, PipelineSettings
    from service.sinks import open_sink, totals_from_stats

    endpoint = f"tcp/127.0.0.1:{_free_port()}"
    model = str(args.model)
    svc_settings = ServiceSettings(
        prefix="rgbd", instance="demo",
        zenoh=ZenohSettings(mode="peer", listen=(endpoint,), multicast=False),
        pipeline=PipelineSettings(classifier=ClassifierSettings(model=model)))
    save_toml(out / "config.toml", {"demo": to_mapping(demo), "scene": to_mapping(scene),
                                    "service": to_mapping(svc_settings)})
    received: dict[int, Detections] = {}
    lock = threading.Lock()

    def on_det(det: Detections, _extras: dict[str, Any]) -> None:
        with lock:
            received[det.sequence] = det

    frames: dict[int, tuple[Frame, GroundTruth]] = {}
    t0 = time.perf_counter()
    keep_freed_blocks(svc_settings.keep_freed_mb)  # this process is the demo's service
    pipeline = Pipeline(svc_settings.pipeline)
    sink = open_sink(out / "run.xlsx", run_info={"config": to_mapping(svc_settings),
                                                  "model": pipeline.model_card})
    with DetectionService(svc_settings, pipeline=pipeline, sinks=[sink]) as svc, \
            open_session(ZenohSettings(mode="peer", connect=(endpoint,), multicast=False)) as client:
        sub = subscribe_detections(client, on_det, prefix=svc.prefix, source="demo")
        try:
            if not wait_for(lambda: _connected(client), timeout=5.0):
                raise ConfigError(f"demo: the client could not reach the service at {endpoint}")
            publisher = FramePublisher(client, prefix=svc.prefix)
            for frame, truth in tqdm(generate_sequence(scene, seed=demo.seed), total=demo.frames,
                                     desc="demo (publish)", unit="frame"):
                f = Frame(frame.color, frame.depth, frame.intrinsics, frame.channel_order,
                          frame.timestamp_ns, frame.sequence, "demo", frame.pose)
                frames[f.sequence] = (f, truth)
                publisher.publish(f)
                _pace(t0, len(frames), _FPS)
            wait_for(lambda: svc.idle() and len(received) + svc.stats.totals()["dropped"]
                     >= demo.frames, timeout=30.0)
            time.sleep(0.2)  # the last detections message in flight
        finally:
            sub.undeclare()  # type: ignore[no-untyped-call]
        totals = svc.stats.totals()
    sink.close(totals_from_stats(totals))  # the workers have stopped: every detection is in
    elapsed = time.perf_counter() - t0
    return _report(out, demo, frames, received, totals, elapsed)


_FPS = 15.0  # the generated sequence's frame rate


def _pace(t0: float, sent: int, fps: float) -> None:
    delay = t0 + sent / fps - time.perf_counter()
    if delay > 0:
        time.sleep(delay)


def _connected(session: Any) -> bool:
    return any(True for _ in session.info.peers_zid())


def _moved(truth: GroundTruth, j: int | None, first_seen: dict[int, np.ndarray]) -> float:
    """Metres truth object ``j`` has moved (world frame) since it was first seen; NaN for none."""
    if j is None:
        return math.nan
    return float(np.linalg.norm(truth.center_world[j] - first_seen[int(truth.ids[j])]))


def _report(out: Path, demo: DemoSettings, frames: dict[int, tuple[Frame, GroundTruth]],
            received: dict[int, Detections], totals: dict[str, int], elapsed: float) -> int:
    score = SegmentationScore()
    rows: list[dict[str, Any]] = []
    first_seen: dict[int, np.ndarray] = {}  # truth object id -> world position when first seen
    for seq in sorted(frames):
        t = frames[seq][1]
        for k, oid in enumerate(t.ids.tolist()):
            first_seen.setdefault(int(oid), np.asarray(t.center_world[k], np.float64))
    for seq in sorted(received):
        frame, truth = frames[seq]
        det = received[seq]
        pred = _labels_from_boxes(frame, det)
        fs = score_frame(pred, len(det), truth.labels, len(truth.ids), iou_threshold=0.5)
        score.add(fs)
        img = detection_picture(frame.bgr(), det)
        if (png := encode_png(img)) is not None:
            atomic_write_bytes(out / "frames" / f"{seq:06d}.png", png)
        truth_of = dict(zip(fs.matched_pred.tolist(), fs.matched_truth.tolist(), strict=True))
        rows = []
        for i in range(len(det)):
            j = truth_of.get(i)
            rows.append({
                "id": int(det.track_ids[i]), "class": det.class_names[i],
                "score": float(det.scores[i]), "distance_m": float(det.distances[i]),
                "state": det.states[i],
                "truth_class": truth.classes[j] if j is not None else "(none)",
                "truth_distance_m": float(truth.surface_distance[j]) if j is not None else math.nan,
                "truth_moved_m": _moved(truth, j, first_seen),
            })
    if received:
        last = frames[max(received)][0]
        if (png := encode_png(colorize_depth(last.depth))) is not None:
            atomic_write_bytes(out / "depth_last.png", png)
    s = score.summary()
    summary = {"frames_published": len(frames), "frames_answered": len(received), **totals,
               "seconds": elapsed, "box_recall": s["recall"],
               "false_positive_rate": s["false_positive_rate"], "last_frame": rows}
    atomic_write_text(out / "summary.json", json.dumps(summary, indent=2) + "\n")
    print(f"\nlast answered frame: {len(rows)} objects")
    print(f"{'id':>3}  {'class':<13} {'score':>5} {'distance':>10} {'state':<8} "
          f"{'truth class':<13} {'truth dist':>10} {'truth moved':>11}")
    for r in rows:
        moved = r["truth_moved_m"]
        print(f"{r['id']:>3}  {r['class']:<13} {r['score']:>5.2f} {_fmt(r['distance_m']):>10} "
              f"{r['state']:<8} {r['truth_class']:<13} {_fmt(r['truth_distance_m']):>10} "
              f"{'' if math.isnan(moved) else f'{moved * 100:.1f} cm':>11}")
    print("(truth moved: since the object was first seen.  The tracker calls it dynamic once it is "
          "more than 5 cm from where it settled for 3 frames in a row, so a slow mover just past "
          "5 cm may still read static)")
    print(f"\n{len(frames)} frames published over Zenoh (loopback, multicast off), "
          f"{len(received)} answered, {totals['dropped']} dropped, {totals['rejected']} rejected, "
          f"in {elapsed:.1f} s; objects found (box IoU >= 0.5) {s['recall']:.1%}, "
          f"false positives {s['false_positive_rate']:.1%}")
    print(f"wrote {out}/frames/*.png, run.xlsx (experiment log), depth_last.png, summary.json, "
          "config.toml")
    return 0 if received else 1


def _labels_from_boxes(frame: Frame, det: Detections) -> NDArray[np.int32]:
    """A label image of the detections' boxes (for scoring against the truth masks)."""
    lab = np.zeros(frame.shape, np.int32)
    order = np.argsort(-(det.boxes[:, 2].astype(np.int64) * det.boxes[:, 3]))  # small boxes on top
    for i in order.tolist():
        x, y, w, h = (int(v) for v in det.boxes[i])
        lab[y:y + h, x:x + w] = i + 1
    return lab
