"""Before/after check of the 3D tracker: the same detections in, the same outputs out.

    python bench/tracking_identity.py --write before.pkl   # with the code before a change
    python bench/tracking_identity.py --check before.pkl   # with the code after it

``--write`` builds the input sequences and stores them with the tracker's outputs (ids,
states, speeds, displacements, centres, sizes, frame id of every frame); ``--check`` replays
the stored inputs through today's tracker and compares: ids, states and frame ids must be
equal, floats equal within ``--tolerance`` (NaN where NaN).  The sequences:

* busy desks (``bench/tracking_scenes.crowd``): 5, 22 and 50 objects, two seeds each, with
  the default settings and with touchier ones (short still time, few settle frames, a low
  re-segmentation gap: more state changes, re-segmentations and undos);
* 300 scenes in the manner of ``tests/service/test_tracking_properties.py``;
* generated sequences (``segmentation.synthetic``, 6-14 objects) through the real
  segmentation and measurement (no classifier), in camera and in world coordinates (the
  frames' poses passed).
"""

from __future__ import annotations

import argparse
import dataclasses
import pickle
import sys
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
sys.path[:] = [str(ROOT), *(p for p in sys.path if Path(p or ".").resolve() != ROOT / "bench")]

import numpy as np

from bench.tracking_scenes import crowd, random_scene
from segmentation.synthetic import SceneConfig
from service.detections import Detections
from service.tracking import Coordinates, MotionTracker, TrackerSettings
from service.tracking.evaluate import collect_sequence

TOLERANCE = 1e-9
CROWD_SIZES = (5, 22, 50)
CROWD_SEEDS = (0, 1)
CROWD_FRAMES = 90
PROPERTY_SCENES = 300
GENERATED_SEEDS = (7000, 7001, 7002, 7003, 7004)
GENERATED_FRAMES = 40
TOUCHY = TrackerSettings(still_time_s=0.3, settle_frames=3, resegment_gap=0.1, dynamic_frames=2)

Case = tuple[str, TrackerSettings, list[Detections], list[Any]]
"""name, settings, frames, poses (None in camera mode)."""


def cases() -> list[Case]:
    """Every input sequence with the settings it runs under."""
    out: list[Case] = []
    for n in CROWD_SIZES:
        for seed in CROWD_SEEDS:
            seq = crowd(n, frames=CROWD_FRAMES, seed=seed)
            out.append((f"crowd {n} seed {seed}", TrackerSettings(), seq, [None] * len(seq)))
            out.append((f"crowd {n} seed {seed} touchy", TOUCHY, seq, [None] * len(seq)))
    for seed in range(PROPERTY_SCENES):
        seq = random_scene(seed)
        out.append((f"property scene {seed}", TrackerSettings(), seq, [None] * len(seq)))
    config = SceneConfig(n_frames=GENERATED_FRAMES, n_objects=(6, 14), dropout_probability=0.05)
    world = TrackerSettings(coordinates=Coordinates.WORLD)
    for seed in GENERATED_SEEDS:
        recs = [r for r in collect_sequence(config, seed=seed) if not r.dropped]
        dets = [r.detections for r in recs]
        out.append((f"generated {seed}", TrackerSettings(), dets, [None] * len(dets)))
        out.append((f"generated {seed} world", world, dets, [r.pose for r in recs]))
    return out


def run(settings: TrackerSettings, frames: list[Detections], poses: list[Any]) -> list[dict[str, Any]]:
    """The tracker's output columns on every frame."""
    tracker = MotionTracker(settings)
    outs = []
    for det, pose in zip(frames, poses, strict=True):
        o = tracker(det, pose=pose)
        outs.append({"track_ids": np.array(o.track_ids), "states": o.states,
                     "speeds": np.array(o.speeds), "displacements": np.array(o.displacements),
                     "centers": np.array(o.centers), "sizes": np.array(o.sizes),
                     "frame_id": o.frame_id})
    return outs


def compare(name: str, before: list[dict[str, Any]], after: list[dict[str, Any]], tol: float
            ) -> tuple[list[str], float, int]:
    """Differences (as messages), the largest float difference, frames compared."""
    problems: list[str] = []
    worst = 0.0
    for k, (b, a) in enumerate(zip(before, after, strict=True)):
        for key in ("track_ids", "states", "frame_id"):
            if not np.array_equal(np.asarray(b[key]), np.asarray(a[key])):
                problems.append(f"{name} frame {k}: {key} {b[key]} -> {a[key]}")
        for key in ("speeds", "displacements", "centers", "sizes"):
            x, y = np.asarray(b[key]), np.asarray(a[key])
            if not np.array_equal(np.isnan(x), np.isnan(y)):
                problems.append(f"{name} frame {k}: {key} NaN pattern differs")
                continue
            diff = float(np.nanmax(np.abs(x - y), initial=0.0))
            worst = max(worst, diff)
            if diff > tol:
                problems.append(f"{name} frame {k}: {key} differs by {diff:.3g}")
    return problems, worst, len(before)


def main(argv: list[str] | None = None) -> int:
    """Write the snapshot or check against it; 1 on a difference."""
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    mode = ap.add_mutually_exclusive_group(required=True)
    mode.add_argument("--write", type=Path, metavar="FILE", help="store inputs and today's outputs")
    mode.add_argument("--check", type=Path, metavar="FILE", help="compare today's outputs with FILE's")
    ap.add_argument("--tolerance", type=float, default=TOLERANCE)
    a = ap.parse_args(argv)
    if a.write is not None:
        snapshot = [(name, dataclasses.asdict(s), frames, poses, run(s, frames, poses))
                    for name, s, frames, poses in cases()]
        with a.write.open("wb") as f:
            pickle.dump(snapshot, f)
        n_frames = sum(len(c[2]) for c in snapshot)
        print(f"{len(snapshot)} sequences, {n_frames} frames written to {a.write}")
        return 0
    with a.check.open("rb") as f:
        stored = pickle.load(f)  # our own snapshot file
    problems: list[str] = []
    worst, n_frames, exact = 0.0, 0, 0
    for name, fields, frames, poses, before in stored:
        got, w, n = compare(name, before, run(TrackerSettings(**fields), frames, poses), a.tolerance)
        problems += got
        worst, n_frames, exact = max(worst, w), n_frames + n, exact + (w == 0.0)
    for p in problems[:20]:
        print(p)
    print(f"{len(stored)} sequences, {n_frames} frames: {len(problems)} differences; "
          f"largest float difference {worst:.3g} (tolerance {a.tolerance:g}); "
          f"{exact} of {len(stored)} sequences bit-identical")
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
