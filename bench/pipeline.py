"""The whole pipeline per frame, stage by stage, against YOLO11n's inference in the same run.

Issue 17's table: for real 640x480 frames (the two TUM desk frames, the two uois tabletop
frames, the TUM office desk) and generated 8-object scenes at 640x480 and 1920x1080, the
default pipeline (``service.pipeline.Pipeline``: default settings and shipped model, with
tracking) runs each frame as the ``i``-th of a still camera, ``--warmup`` times and then
``--repeat`` times; the table shows the median whole-pipeline time, frames/s, the number of
regions, each stage's median (``Detections.timings_ms``) and the ratio against YOLO11n.
The table is printed twice: as the service runs by default, where a still camera's unchanged
crops keep their class without a network call (``service.crop_memory``: "crops reused"), and
with that reuse off ("every crop classified", the cost of a scene that changes every frame).

YOLO11n (a peer's network, ``../shared/bench/yolo11n_640.onnx``, never copied into the
project) is timed in the same run on the same machine: onnxruntime, ``--yolo-threads``
intra-op threads (2: this machine's cores), a 1x3x640x640 float32 input (the first real
frame letterboxed and scaled to 0..1, done once, outside the timing), median of
``--repeat`` calls after ``--warmup``: its inference alone, the figure the issue compares
with.  "vs YOLO" = YOLO11n ms / pipeline ms (higher is faster than YOLO).  Without
``../shared/bench`` (or with ``--no-yolo``) that column is skipped.

    python bench/pipeline.py [--repeat 15] [--warmup 3] [--yolo-threads 2]

Run from the repository root on a quiet machine; figures drift 10-30 % with other load.
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics
import sys
import time
from dataclasses import dataclass
from pathlib import Path

# run as a script, bench/ comes first on sys.path and bench/segmentation.py would shadow the
# ``segmentation`` package; the repository root is needed for tests.segmentation.real_scenes
ROOT = Path(__file__).resolve().parents[1]
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import cv2
import numpy as np
from numpy.typing import NDArray

from segmentation.frame import Frame
from segmentation.synthetic import SceneConfig, generate_scene
from service.crop_memory import CropMemorySettings
from service.pipeline import Pipeline, PipelineSettings

YOLO = ROOT.parent / "shared" / "bench" / "yolo11n_640.onnx"
YOLO_SIDE = 640
STAGES = ("segment", "measure", "crop", "classify", "track")
FRAME_NS = 33_333_333  # a 30 Hz camera's frame period
#: issue 17's bars: the pipeline at least this many times faster than YOLO11n's inference
GOAL_REAL, GOAL_GENERATED = 4.0, 6.0
#: the frame groups of the table: label -> real scene names (tests/segmentation/real_scenes)
REAL_GROUPS = {"real TUM desk 640x480": ("desk_1", "desk_2"),
               "real TUM office 640x480": ("tum_office",),
               "real tabletop 640x480": ("uois_1", "uois_2")}
GENERATED = {"generated 8 obj 640x480": (640, 480), "generated 8 obj 1920x1080": (1920, 1080)}
GENERATED_SEEDS = (0, 1)
NO_BAR = {"generated 8 obj 1920x1080", "real TUM office 640x480"}  # the issue sets no ratio there


@dataclass(frozen=True, slots=True)
class Row:
    """One line of the table: medians over every timed call of the group's frames."""

    label: str
    real: bool
    regions: float
    total_ms: float
    stages_ms: dict[str, float]


def groups() -> dict[str, tuple[bool, list[Frame]]]:
    """The table's frame groups: label -> (real?, frames)."""
    from tests.segmentation.real_scenes import load_scene  # the repository's test data

    out: dict[str, tuple[bool, list[Frame]]] = {
        label: (True, [load_scene(n) for n in names]) for label, names in REAL_GROUPS.items()}
    for label, (w, h) in GENERATED.items():
        cfg = SceneConfig(width=w, height=h, n_objects=(8, 8))
        out[label] = (False, [dataclasses.replace(generate_scene(cfg, seed=s)[0], source=f"gen_{s}")
                              for s in GENERATED_SEEDS])
    return out


def time_group(pipe: Pipeline, label: str, real: bool, frames: list[Frame], *, warmup: int,
               repeat: int) -> Row:
    """Each frame of the group as a still camera's stream: ``warmup`` calls, then ``repeat``."""
    totals: list[float] = []
    stages: dict[str, list[float]] = {k: [] for k in STAGES}
    regions: list[int] = []
    for f in frames:
        pipe.forget(f.source)
        for i in range(warmup + repeat):
            det = pipe(dataclasses.replace(f, sequence=i, timestamp_ns=i * FRAME_NS))
            if i < warmup:
                continue
            t = det.timings_ms
            totals.append(t["total"])
            for k in STAGES:
                stages[k].append(t.get(k, 0.0))
            regions.append(len(det))
    return Row(label, real, statistics.median(regions), statistics.median(totals),
               {k: statistics.median(v) for k, v in stages.items()})


def letterbox(bgr: NDArray[np.uint8]) -> NDArray[np.float32]:
    """``bgr`` as YOLO's input: resized to fit 640x640, padded grey, RGB, 0..1, NCHW."""
    h, w = bgr.shape[:2]
    r = YOLO_SIDE / max(h, w)
    nw, nh = round(w * r), round(h * r)
    canvas = np.full((YOLO_SIDE, YOLO_SIDE, 3), 114, np.uint8)
    top, left = (YOLO_SIDE - nh) // 2, (YOLO_SIDE - nw) // 2
    canvas[top:top + nh, left:left + nw] = cv2.resize(bgr, (nw, nh), interpolation=cv2.INTER_LINEAR)
    rgb = canvas[:, :, ::-1].astype(np.float32) / np.float32(255.0)
    return np.ascontiguousarray(rgb.transpose(2, 0, 1)[None])


def time_yolo(frame: Frame, *, threads: int, warmup: int, repeat: int) -> float:
    """YOLO11n's inference alone on ``frame`` (median ms)."""
    import onnxruntime as ort

    opts = ort.SessionOptions()
    opts.intra_op_num_threads = threads
    opts.inter_op_num_threads = 1
    sess = ort.InferenceSession(str(YOLO), opts, providers=["CPUExecutionProvider"])
    name = sess.get_inputs()[0].name
    x = letterbox(np.ascontiguousarray(frame.bgr()))
    times = []
    for i in range(warmup + repeat):
        t0 = time.perf_counter()
        sess.run(None, {name: x})
        if i >= warmup:
            times.append((time.perf_counter() - t0) * 1e3)
    return statistics.median(times)


def print_table(rows: list[Row], yolo_ms: float | None) -> None:
    head = (f"{'frames':<27} {'regions':>7} {'pipeline ms':>11} {'fps':>6}  "
            + " / ".join(STAGES) + " ms")
    if yolo_ms is not None:
        head += f"  {'vs YOLO11n':>10}  goal"
    print(head)
    for r in rows:
        split = " / ".join(f"{r.stages_ms[k]:.1f}" for k in STAGES)
        line = (f"{r.label:<27} {r.regions:>7.0f} {r.total_ms:>11.1f} {1e3 / r.total_ms:>6.0f}  "
                f"{split:<{len(' / '.join(STAGES)) + 3}}")
        if yolo_ms is not None:
            ratio = yolo_ms / r.total_ms
            if r.label in NO_BAR:
                line += f"  {ratio:>9.2f}x  -"
            else:
                goal = GOAL_REAL if r.real else GOAL_GENERATED
                line += f"  {ratio:>9.2f}x  {goal:.0f}x {'met' if ratio >= goal else 'MISSED'}"
        print(line)


def main() -> None:
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--repeat", type=int, default=15, help="timed calls per frame (median kept)")
    ap.add_argument("--warmup", type=int, default=3, help="untimed calls per frame first")
    ap.add_argument("--yolo-threads", type=int, default=2, help="onnxruntime intra-op threads")
    ap.add_argument("--no-yolo", action="store_true", help="skip the YOLO11n column")
    a = ap.parse_args()
    pipe = Pipeline(PipelineSettings())
    fresh = Pipeline(PipelineSettings(reuse=CropMemorySettings(enabled=False)),
                     classifier=pipe.classifier)
    tables: dict[str, list[Row]] = {"crops reused (default)": [], "every crop classified": []}
    frame_groups = groups()
    for label, (real, frames) in frame_groups.items():
        for rows, p in zip(tables.values(), (pipe, fresh), strict=True):
            rows.append(time_group(p, label, real, frames, warmup=a.warmup, repeat=a.repeat))
        print(f"  timed {label}", file=sys.stderr)
    yolo_ms = None
    if not a.no_yolo and YOLO.is_file():
        first = frame_groups[next(iter(REAL_GROUPS))][1][0]
        yolo_ms = time_yolo(first, threads=a.yolo_threads, warmup=a.warmup, repeat=a.repeat)
        print(f"YOLO11n inference alone ({YOLO.name}, onnxruntime, {a.yolo_threads} threads, "
              f"1x3x640x640): {yolo_ms:.1f} ms median of {a.repeat}")
    elif not a.no_yolo:
        print(f"YOLO11n column skipped: {YOLO} not found")
    for title, rows in tables.items():
        print(f"\n{title}:")
        print_table(rows, yolo_ms)


if __name__ == "__main__":
    main()
