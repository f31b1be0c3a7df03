"""Segmentation and measurement speed, in one run, at 640x480 and 1920x1080.

Prints ms per frame of each preset, of the measurement step and of the original
per-pixel Python distance loop (the reference), with the ratios:

    python bench/segmentation.py [--scenes 8] [--repeat 5]

Goals (issue 2): rgbd at 640x480 no slower than 1.5x seed; measurement >= 1000x faster
than the per-pixel loop.  Frames are generated tabletop scenes with 4-8 objects.
"""

from __future__ import annotations

import argparse
import functools
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path

# run as a script, this file's folder comes first on sys.path and its name would shadow the
# ``segmentation`` package
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]

import numpy as np

from segmentation.frame import Frame, Intrinsics
from segmentation.loaders import load_frame
from segmentation.measure import measure
from segmentation.regions import Regions
from segmentation.segment import Segmenter, segment
from segmentation.synthetic import SceneConfig, generate_scene, generate_sequence

SIZES = ((640, 480), (1920, 1080))


def per_pixel_loop(frame: Frame, regions: Regions) -> list[float]:
    """The original's way: a Python loop over every pixel of the frame, each pixel with a
    reading deprojected through the inverse camera matrix and kept for the object it belongs
    to; then per object the median depth at the mean pixel (the quantity ``measure`` computes,
    checked below)."""
    k_inv = np.linalg.inv(frame.intrinsics.matrix)
    n = len(regions)
    points: list[list[np.ndarray]] = [[] for _ in range(n)]
    pixels: list[list[tuple[int, int]]] = [[] for _ in range(n)]
    depth, labels = frame.depth, regions.labels
    for v in range(frame.shape[0]):
        for u in range(frame.shape[1]):
            z = float(depth[v, u])
            if not 0.3 <= z <= 8.0:  # no reading (NaN fails both comparisons) or out of range
                continue
            point = k_inv @ np.array([u, v, 1.0]) * z  # the point cloud, pixel by pixel
            lab = int(labels[v, u])
            if lab > 0:
                points[lab - 1].append(point)
                pixels[lab - 1].append((u, v))
    out = []
    k = frame.intrinsics
    for i in range(n):
        if not points[i]:
            out.append(float("nan"))
            continue
        z = float(np.median([p[2] for p in points[i]]))
        uu = sum(p[0] for p in pixels[i]) / len(pixels[i])
        vv = sum(p[1] for p in pixels[i]) / len(pixels[i])
        xx, yy = (uu - k.cx) / k.fx * z, (vv - k.cy) / k.fy * z
        out.append(float(np.sqrt(xx * xx + yy * yy + z * z)))
    return out


def best_ms(fn: Callable[[], object], repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        times.append((time.perf_counter() - t) * 1000.0)
    return min(times)


def time_size(w: int, h: int, scenes: int, repeat: int) -> str:
    cfg = SceneConfig(width=w, height=h, n_objects=(4, 8))
    frames = [generate_scene(cfg, seed=100 + i)[0] for i in range(scenes)]
    seed_ms, rgbd_ms, meas_ms, counts = [], [], [], []
    for f in frames:
        seed_ms.append(best_ms(functools.partial(segment, f, preset="seed"), repeat))
        rgbd_ms.append(best_ms(functools.partial(segment, f, preset="rgbd"), repeat))
        regions = segment(f)
        counts.append(len(regions))
        meas_ms.append(best_ms(functools.partial(measure, f, regions), repeat))
    # a video: the segmenter reuses the support plane from frame to frame
    seg = Segmenter()
    video = list(generate_sequence(SceneConfig(width=w, height=h, n_objects=(4, 8),
                                               n_frames=scenes + 1), seed=99))
    seg(video[0][0])
    video_ms = [best_ms(functools.partial(seg, f), 1) for f, _ in video[1:]]
    f0 = frames[0]
    r0 = segment(f0)
    t = time.perf_counter()
    ref = per_pixel_loop(f0, r0)
    loop_ms = (time.perf_counter() - t) * 1000.0
    if not np.allclose(np.asarray(ref), measure(f0, r0).distance_m, equal_nan=True, rtol=1e-6):
        raise SystemExit("measure() disagrees with the per-pixel reference")
    m0 = best_ms(functools.partial(measure, f0, r0), max(repeat, 20))  # short: noise-prone
    s, r, m = statistics.median(seed_ms), statistics.median(rgbd_ms), statistics.median(meas_ms)
    return (f"{w}x{h:<6} {s:8.2f} {r:8.2f} {r / s:9.2f}x {statistics.median(video_ms):13.2f} "
            f"{m:10.3f} {loop_ms:9.1f} {loop_ms / m0:11.0f}x {statistics.median(counts):7.1f}")


def main() -> None:
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--scenes", type=int, default=8, help="generated scenes per size")
    ap.add_argument("--repeat", type=int, default=5, help="timing repeats (best is kept)")
    args = ap.parse_args()
    print(f"{'size':>10} {'seed ms':>8} {'rgbd ms':>8} {'rgbd/seed':>9} {'rgbd video ms':>13} "
          f"{'measure ms':>10} {'loop ms':>9} {'loop/measure':>12} {'regions':>7}")
    for w, h in SIZES:
        print(time_size(w, h, args.scenes, args.repeat), flush=True)
    desk = Path(__file__).resolve().parent.parent / "tests" / "data" / "slambook_rgbd" / "ch7"
    if desk.is_dir():  # the real TUM desk frame, 640x480
        frame = load_frame(desk / "1.png", desk / "1_depth.png", unit="tum",
                           intrinsics=Intrinsics(520.9, 521.0, 325.1, 249.7, 640, 480))
        s = best_ms(functools.partial(segment, frame, preset="seed"), args.repeat * 3)
        r = best_ms(functools.partial(segment, frame, preset="rgbd"), args.repeat * 3)
        print(f"real TUM desk frame 640x480: seed {s:.2f} ms, rgbd {r:.2f} ms, rgbd/seed {r / s:.2f}x")


if __name__ == "__main__":
    main()
