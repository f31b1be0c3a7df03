"""Registration benchmark on the real RealSense D435 bag (tests/data/realsense_rosbag).

Prints the time to register one 640x480 depth image to color (after the per-intrinsics ray map
is cached) and to resample color into depth, and the edge-alignment score (fraction of depth
discontinuity pixels within 2 px of a color Canny edge, and their mean distance) of the
registered depth against the unregistered depth, the inverse extrinsic and intrinsics only.

    python -m bench.registration [--repeat 10]

(run from the repository root).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

# run as a script, bench/ comes first on sys.path and bench/segmentation.py would shadow the
# ``segmentation`` package
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]

import numpy as np

from segmentation.registration import edge_alignment, register_color, register_depth
from service.ros import Align, BagOptions, BagReader

BAG = Path(__file__).resolve().parents[1] / "tests" / "data" / "realsense_rosbag" / \
    "single_depth_color_640x480.bag"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=10, help="timed repetitions")
    args = ap.parse_args()
    bag = BagReader(BAG, options=BagOptions(align=Align.NONE))
    raw = next(bag.frames())  # depth still in the depth camera, on the color image's grid
    s = bag.streams
    kd, kc, t = s.depth_intrinsics, s.color_intrinsics, s.transform
    register_depth(raw.depth, depth_intrinsics=kd, color_intrinsics=kc, depth_to_color=t)  # warm the cache
    t0 = time.perf_counter()
    for _ in range(args.repeat):
        reg = register_depth(raw.depth, depth_intrinsics=kd, color_intrinsics=kc, depth_to_color=t)
    dt_depth = (time.perf_counter() - t0) / args.repeat
    t0 = time.perf_counter()
    for _ in range(args.repeat):
        register_color(raw.bgr(), raw.depth, depth_intrinsics=kd, color_intrinsics=kc, depth_to_color=t)
    dt_color = (time.perf_counter() - t0) / args.repeat
    print(f"register_depth 640x480 -> 640x480: {dt_depth * 1000:.1f} ms; "
          f"register_color: {dt_color * 1000:.1f} ms")
    print(f"valid registered depth: {np.isfinite(reg).mean():.1%}, median {np.nanmedian(reg):.3f} m")
    variants = {
        "registered (recorded extrinsic)": reg,
        "unregistered (raw depth pixels)": raw.depth,
        "inverse extrinsic": register_depth(raw.depth, depth_intrinsics=kd, color_intrinsics=kc,
                                            depth_to_color=np.linalg.inv(t)),
        "intrinsics only (identity extrinsic)": register_depth(raw.depth, depth_intrinsics=kd,
                                                               color_intrinsics=kc, depth_to_color=np.eye(4)),
    }
    for name, depth in variants.items():
        e = edge_alignment(depth, raw.bgr())
        print(f"{name:38s} score {e.score:.3f}  chamfer {e.chamfer_px:.2f} px  ({e.edge_pixels} edge px)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
