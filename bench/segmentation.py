"""Segmentation and measurement speed, in one run: the labelled real frames, then generated
scenes at 640x480 and 1920x1080.

Prints, for each labelled real frame of the real-scene suite (tests/data/real_scenes), the
ms of each preset (fastest of ``--repeat`` runs, the presets interleaved so a slow spell of
the machine falls on both) and their median over the frames with the ratio rgbd/seed; with
``--baseline REV`` (a git revision, e.g. the commit before a change) the same figures for
that revision's code, timed in a process of its own against the same seed preset (which
both revisions share), so the two ratios compare without the machine's drift; "video" is a
``Segmenter`` given the frame again (a still camera: plane, wall and supports reused).  Then ms per
frame of each preset on generated scenes, of the measurement step and of the original
per-pixel Python distance loop (the reference), with the ratios:

    python bench/segmentation.py [--scenes 8] [--repeat 5] [--baseline 525fe85]

Goals: issue 14, rgbd on the real frames no slower than before it (12-15 ms at 640x480 on
the development machine, rgbd/seed 0.88 there); issue 2, rgbd at 640x480 no slower than
1.5x seed on generated scenes, measurement >= 1000x faster than the per-pixel loop.
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import statistics
import subprocess
import sys
import tempfile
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
ROOT = Path(__file__).resolve().parent.parent

# timed in a process with a baseline revision's code on sys.path: frames from .npz files
_BASELINE_TIMER = """
import json, sys, time
import numpy as np
from segmentation.frame import Frame, Intrinsics
from segmentation.segment import segment
out = {}
for path in sys.argv[2:]:
    d = np.load(path)
    f = Frame(d["color"], d["depth"], Intrinsics(*d["k"].tolist(), d["depth"].shape[1],
              d["depth"].shape[0]))
    best = {"rgbd": 1e9, "seed": 1e9}
    for p in best:
        segment(f, preset=p)
    for _ in range(int(sys.argv[1])):
        for p in best:
            t = time.perf_counter(); segment(f, preset=p)
            best[p] = min(best[p], (time.perf_counter() - t) * 1000.0)
    out[path] = best
print(json.dumps(out))
"""


def time_real_frames(repeat: int) -> dict[str, dict[str, float]]:
    """Fastest ms of each preset on every labelled real frame, the presets interleaved."""
    from tests.segmentation.real_scenes import SCENES, load_scene

    out: dict[str, dict[str, float]] = {}
    for name in SCENES:
        frame = load_scene(name)
        best = {"rgbd": float("inf"), "seed": float("inf"), "video": float("inf")}
        still = Segmenter()  # a still camera: the frame again, plane and supports reused
        still(frame)
        for p in ("rgbd", "seed"):
            segment(frame, preset=p)  # warm
        for _ in range(repeat):
            for p in best:
                t = time.perf_counter()
                if p == "video":
                    still(frame)
                else:
                    segment(frame, preset=p)
                best[p] = min(best[p], (time.perf_counter() - t) * 1000.0)
        out[name] = best
    return out


def time_baseline(rev: str, repeat: int) -> dict[str, dict[str, float]]:
    """The same figures for revision ``rev``'s code (its own process, the same frames)."""
    from tests.segmentation.real_scenes import SCENES, load_scene

    with tempfile.TemporaryDirectory() as tmp:
        tree = Path(tmp) / "tree"
        tree.mkdir()
        got = subprocess.run(["git", "-C", str(ROOT), "archive", rev, "segmentation"],
                             check=False, capture_output=True)
        if got.returncode != 0:
            raise SystemExit(f"--baseline: got {rev!r}; accepted: a git revision of this "
                             f"repository ({got.stderr.decode(errors='replace').strip()})")
        archive = got.stdout
        subprocess.run(["tar", "-x", "-C", str(tree)], input=archive, check=True)
        paths = []
        for name in SCENES:
            f = load_scene(name)
            i = f.intrinsics
            path = Path(tmp) / f"{name}.npz"
            np.savez(path, color=f.bgr(), depth=f.depth, k=np.array([i.fx, i.fy, i.cx, i.cy]))
            paths.append(str(path))
        env = dict(os.environ, PYTHONPATH=str(tree))
        res = subprocess.run([sys.executable, "-c", _BASELINE_TIMER, str(repeat), *paths],
                             check=False, capture_output=True, text=True, env=env, cwd=tmp)
        if res.returncode != 0:  # that revision's code failed (or was killed): say so, whole
            raise SystemExit(f"--baseline {rev}: its timing process exited with "
                             f"{res.returncode}:\n{res.stderr.strip()}")
        times = json.loads(res.stdout)
        return {name: times[p] for name, p in zip(SCENES, paths, strict=True)}


def print_real(times: dict[str, dict[str, float]], base: dict[str, dict[str, float]] | None,
               rev: str) -> None:
    head = f"{'real frame':<12} {'rgbd ms':>8} {'seed ms':>8} {'rgbd/seed':>9} {'video ms':>8}"
    if base is not None:
        head += f" | {rev[:10] + ' rgbd':>16} {'seed':>6} {'rgbd/seed':>9}"
    print(head)
    for name, t in times.items():
        line = (f"{name:<12} {t['rgbd']:8.2f} {t['seed']:8.2f} {t['rgbd'] / t['seed']:8.2f}x "
                f"{t['video']:8.2f}")
        if base is not None:
            b = base[name]
            line += f" | {b['rgbd']:16.2f} {b['seed']:6.2f} {b['rgbd'] / b['seed']:8.2f}x"
        print(line)

    def med(d: dict[str, dict[str, float]], p: str) -> float:
        return statistics.median(v[p] for v in d.values())

    r, s = med(times, "rgbd"), med(times, "seed")
    line = f"{'median':<12} {r:8.2f} {s:8.2f} {r / s:8.2f}x {med(times, 'video'):8.2f}"
    if base is not None:
        br, bs = med(base, "rgbd"), med(base, "seed")
        line += (f" | {br:16.2f} {bs:6.2f} {br / bs:8.2f}x   this code / {rev[:10]}: "
                 f"{(r / s) / (br / bs):.2f}x (by the ratios to seed)")
    print(line, flush=True)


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
    ap.add_argument("--baseline", default=None, metavar="REV",
                    help="also time this git revision's segmentation on the real frames")
    args = ap.parse_args()
    sys.path.insert(0, str(ROOT))  # tests.segmentation.real_scenes: the labelled frames
    base = time_baseline(args.baseline, args.repeat) if args.baseline else None
    print_real(time_real_frames(args.repeat), base, args.baseline or "")
    print()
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
