"""What a frame of a given shape costs the pipeline, as a multiple of a 1080p frame (issue 18).

The wire refuses images over ``WireLimits.max_pixels`` (4 x 1080p) or with a longer side over
``WireLimits.max_aspect`` (4) times the shorter (docs/protocol.md §2.3).  This prints, for the
largest frames those limits accept (and, for comparison, a few they refuse), the median
pipeline time (segment, measure, crop, classify; no tracking) and the peak memory the frame
adds to the process, each also as a multiple of a 1920x1080 frame's::

    python bench/frame_shapes.py [--repeats 5] [--refused]

Each shape runs in a fresh process (spawn): the pipeline is built and warmed on a 640x480
frame, the resident set is read, then the frame is run ``--repeats`` times and the growth of
the peak resident set is its memory.  The scene is a generated table top resized to the shape
(nearest neighbour), so every shape has objects to find.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import resource
import sys
import time
from pathlib import Path

sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]

ACCEPTED = ("1920x1080", "3840x2160", "2160x3840", "5760x1440", "1440x5760", "1080x4320")
"""The 1080p reference, 4K both ways, and the extremes of max_pixels x max_aspect."""
REFUSED = ("540x15360", "64x129600", "1x8294400")
"""Tall frames within max_pixels that max_aspect refuses (the last is issue 18's)."""
_WARM = "640x480"


def _run(shape: str, repeats: int, out: mp.Queue[tuple[str, float, float, int]]) -> None:
    import cv2
    import numpy as np

    from segmentation.frame import Frame, Intrinsics
    from segmentation.synthetic import SceneConfig, generate_scene
    from service.pipeline import Pipeline, PipelineSettings

    scene = generate_scene(SceneConfig(n_objects=(4, 6)), seed=3)[0]
    pipeline = Pipeline(PipelineSettings(track=False))

    def frame(size: str) -> Frame:
        w, h = map(int, size.split("x"))
        color = np.asarray(cv2.resize(scene.color, (w, h), interpolation=cv2.INTER_NEAREST))
        depth = np.asarray(cv2.resize(scene.depth, (w, h), interpolation=cv2.INTER_NEAREST))
        return Frame(color, depth, Intrinsics(0.8 * w, 0.8 * w, w / 2, h / 2, w, h), scene.channel_order)

    pipeline(frame(_WARM))
    base_kb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    f = frame(shape)
    times, n = [], 0
    for _ in range(repeats):
        t0 = time.perf_counter()
        try:
            n = len(pipeline(f))
        except Exception:  # noqa: BLE001 - a shape the pipeline cannot take is a result too
            n = -1
        times.append(time.perf_counter() - t0)
    peak_mb = (resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - base_kb) / 1024
    out.put((shape, sorted(times)[len(times) // 2], peak_mb, n))


def measure(shape: str, repeats: int) -> tuple[str, float, float, int]:
    ctx = mp.get_context("spawn")
    q: mp.Queue[tuple[str, float, float, int]] = ctx.Queue()
    p = ctx.Process(target=_run, args=(shape, repeats, q))
    p.start()
    result = q.get()
    p.join()
    return result


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--refused", action="store_true", help="also the tall frames max_aspect refuses")
    args = ap.parse_args()
    shapes = ACCEPTED + (REFUSED if args.refused else ())
    rows = [measure(s, args.repeats if s not in REFUSED else 1) for s in shapes]
    ref_s, ref_mb = rows[0][1], max(rows[0][2], 1.0)
    print(f"{'shape':>11} {'Mpx':>5} {'aspect':>7} {'ms':>8} {'x1080p':>7} {'+MB':>7} {'x1080p':>7} objects")
    for shape, s, mb, n in rows:
        w, h = map(int, shape.split("x"))
        print(f"{shape:>11} {w * h / 1e6:5.2f} {max(w, h) / min(w, h):7.3g} {s * 1e3:8.1f} {s / ref_s:7.2f} "
              f"{mb:7.0f} {mb / ref_mb:7.2f} {n if n >= 0 else 'failed'}")


if __name__ == "__main__":
    main()
