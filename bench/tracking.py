"""Tracking quality and cost on generated sequences with known motion (issue 5).

Generates sequences (1-8 objects, some static, some moving -- half of the movers slowly at
2-5 cm/s, half at 0.1-0.3 m/s -- with the generator's Kinect-like depth noise and a few missed
frames), runs the real segmentation, measurement and classifier on every frame, matches each
detection to its truth object by mask IoU, then replays the detections through the tracker
(missed frames are not given to it) and prints:

    python bench/tracking.py [--sequences 24] [--frames 50] [--jobs 2] [--cache FILE]
    python bench/tracking.py --speed-only [--baseline 1c2bdb0] [--rounds 5]

* static/dynamic correct on confirmed object-frames (goal >= 98 %; "correct" is defined in
  docs/tracking.md and service/tracking/evaluate.py),
* static objects ever reported dynamic (goal 0),
* id switches per 1,000 confirmed object-frames (goal <= 1),
* the tracker's cost per frame (ms),

for camera coordinates, world coordinates (the frames' poses passed in), and, for reference,
the original rule (``mode="seed"``).  ``--cache FILE`` keeps the detections (a pickle) so a
second run only replays the tracker.

Then (alone with ``--speed-only``) the tracker's speed on busy desks of 5, 22 and 50 objects
(``bench/tracking_scenes.crowd``: 60 frames at 15 fps, a third of the objects moving, noise,
re-segmentations, missed detections): ms per frame (median over the frames after the first
ten, the best of ``--rounds`` runs), today's code and the ``--baseline`` revision's (its
``service``, ``segmentation`` and ``models`` from git, timed in a process of its own; today's
in another, the two alternating each round), and their ratio.  The default baseline is the
last commit before the tracker was vectorised (issue 17).
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import json
import os
import pickle
import subprocess
import sys
import tempfile
import time
from multiprocessing import Pool
from pathlib import Path

# run as a script, this file's folder comes first on sys.path and its name would shadow the
# ``segmentation`` package
sys.path[:] = [str(Path(__file__).resolve().parent.parent),
               *(p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent)]

from segmentation.synthetic import SceneConfig
from service.tracking import Coordinates, TrackerMode, TrackerSettings, make_tracker_factory
from service.tracking.evaluate import (
    DEFAULT_DELAY_FRAMES,
    DEFAULT_MARGIN_M,
    FrameRecord,
    TrackingScore,
    collect_sequence,
    score,
)

GOAL_ACCURACY = 0.98
GOAL_SWITCHES_PER_1000 = 1.0
ROOT = Path(__file__).resolve().parent.parent
BASELINE = "1c2bdb0"
"""The last commit before the tracker was vectorised (issue 17)."""
SPEED_SIZES = (5, 22, 50)
SPEED_FRAMES = 60
WARMUP_FRAMES = 10
BASELINE_PATHS = ("service", "segmentation", "models/__init__.py", "models/metadata.py")

# timed in a process of its own, with one revision's code first on sys.path
_SPEED_TIMER = """
import json, pickle, sys, time
from service.tracking import MotionTracker
with open(sys.argv[1], "rb") as f:
    crowds = pickle.load(f)
out = {}
for n, frames in crowds.items():
    best = float("inf")
    for _ in range(int(sys.argv[2])):
        tracker, ms = MotionTracker(), []
        for det in frames:
            t = time.perf_counter(); tracker(det); ms.append((time.perf_counter() - t) * 1000.0)
        ms = sorted(ms[int(sys.argv[3]):])
        best = min(best, ms[len(ms) // 2])
    out[n] = best
print(json.dumps(out))
"""


def _collect(seed: int, config: SceneConfig, classify: bool) -> list[FrameRecord]:
    """One sequence's detections matched to truth (a picklable worker for the pool)."""
    return collect_sequence(config, seed=seed, classify=classify)


def collect_all(config: SceneConfig, seeds: list[int], *, classify: bool, jobs: int
                ) -> list[list[FrameRecord]]:
    """Every seed's sequence, ``jobs`` processes at a time."""
    work = functools.partial(_collect, config=config, classify=classify)
    if jobs <= 1:
        return [work(s) for s in seeds]
    with Pool(jobs) as pool:
        return pool.map(work, seeds)


def report(name: str, r: TrackingScore, *, goals: bool = True) -> bool:
    """Print one tracker's figures; True if they meet the issue's goals."""
    ok = (r.accuracy >= GOAL_ACCURACY and r.static_reported_dynamic == 0
          and r.switches_per_1000 <= GOAL_SWITCHES_PER_1000)
    ms = sorted(r.track_ms)
    p50 = ms[len(ms) // 2] if ms else float("nan")
    p99 = ms[min(len(ms) - 1, int(0.99 * len(ms)))] if ms else float("nan")
    mean = sum(ms) / len(ms) if ms else float("nan")
    verdict = ("PASS" if ok else "FAIL") if goals else "(reference)"
    print(f"\n{name}: {verdict}")
    print(f"  confirmed object-frames        {r.confirmed:6d} of {r.object_frames} matched "
          f"({r.confirmed / max(1, r.object_frames):.1%})")
    print(f"  static/dynamic correct         {r.accuracy:8.2%}   goal >= {GOAL_ACCURACY:.0%}")
    print(f"    static object-frames         {r.static_frames:6d}, reported dynamic "
          f"{r.static_reported_dynamic} (goal 0)")
    print(f"    moving object-frames         {r.moving_frames:6d}, of which {r.moving_required_dynamic} "
          f"past epsilon + allowance, {r.moving_missed} of those not dynamic")
    print(f"  id switches                    {r.id_switches:6d}   = {r.switches_per_1000:.2f} per 1,000 "
          f"(goal <= {GOAL_SWITCHES_PER_1000:g})")
    print(f"  tracking cost per frame        mean {mean:.3f} ms, p50 {p50:.3f}, p99 {p99:.3f}, "
          f"max {max(ms) if ms else float('nan'):.3f}")
    return ok


def _time_tree(tree: Path, crowds: Path, repeat: int) -> dict[str, float]:
    """ms per frame of each crowd with the code under ``tree``."""
    env = dict(os.environ, PYTHONPATH=str(tree), OMP_NUM_THREADS="1")
    res = subprocess.run([sys.executable, "-c", _SPEED_TIMER, str(crowds), str(repeat), str(WARMUP_FRAMES)],
                         check=False, capture_output=True, text=True, env=env, cwd=crowds.parent)
    if res.returncode != 0:
        raise SystemExit(f"timing the tracker under {tree} failed ({res.returncode}):\n{res.stderr.strip()}")
    times: dict[str, float] = json.loads(res.stdout)
    return times


def speed(baseline: str, rounds: int, repeat: int = 3) -> None:
    """Print ms per frame at 5, 22 and 50 objects, today's code and ``baseline``'s, and the ratio."""
    from bench.tracking_scenes import crowd

    with tempfile.TemporaryDirectory() as tmp:
        old = Path(tmp) / "baseline"
        old.mkdir()
        got = subprocess.run(["git", "-C", str(ROOT), "archive", baseline, *BASELINE_PATHS],
                             check=False, capture_output=True)
        if got.returncode != 0:
            raise SystemExit(f"--baseline: got {baseline!r}; accepted: a git revision of this "
                             f"repository ({got.stderr.decode(errors='replace').strip()})")
        subprocess.run(["tar", "-x", "-C", str(old)], input=got.stdout, check=True)
        crowds = Path(tmp) / "crowds.pkl"
        with crowds.open("wb") as f:
            pickle.dump({n: crowd(n, frames=SPEED_FRAMES, seed=n) for n in SPEED_SIZES}, f)
        new_ms: dict[str, float] = {}
        old_ms: dict[str, float] = {}
        for _ in range(rounds):  # alternate, so a slow spell of the machine falls on both
            for best, tree in ((new_ms, ROOT), (old_ms, old)):
                for size, ms in _time_tree(tree, crowds, repeat).items():
                    best[size] = min(best.get(size, float("inf")), ms)
    print(f"\ntracker speed, busy desks ({SPEED_FRAMES} frames at 15 fps; ms per frame, median after "
          f"{WARMUP_FRAMES} frames, best of {rounds} rounds x {repeat}); baseline {baseline}")
    print(f"  {'objects':>7}  {'now ms':>7}  {'baseline ms':>11}  {'faster':>6}")
    for n in SPEED_SIZES:
        k = str(n)
        print(f"  {n:7d}  {new_ms[k]:7.3f}  {old_ms[k]:11.3f}  {old_ms[k] / new_ms[k]:5.2f}x")


def main(argv: list[str] | None = None) -> int:
    """Collect (or read) the detections, replay them through each tracker, print; 1 if a goal fails."""
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sequences", type=int, default=24)
    ap.add_argument("--frames", type=int, default=50)
    ap.add_argument("--seed", type=int, default=5000, help="first generator seed")
    ap.add_argument("--dropout", type=float, default=0.05, help="probability of a missed frame")
    ap.add_argument("--moving", type=float, default=0.4, help="probability an object moves")
    ap.add_argument("--slow", type=float, default=0.5, help="share of movers at 2-5 cm/s")
    ap.add_argument("--noise", type=float, default=SceneConfig().depth_noise_at_1m,
                    help="depth noise sigma at 1 m (m), growing with z squared")
    ap.add_argument("--no-classify", action="store_true", help="skip the CNN (all classes unknown)")
    ap.add_argument("--jobs", type=int, default=2, help="processes generating and segmenting")
    ap.add_argument("--cache", type=Path, help="pickle of the detections: read if present, else written")
    ap.add_argument("--speed-only", action="store_true", help="only the speed table (no segmentation)")
    ap.add_argument("--baseline", default=BASELINE, metavar="REV",
                    help="git revision whose tracker the speed table compares with")
    ap.add_argument("--rounds", type=int, default=5, help="speed: rounds of (today, baseline)")
    a = ap.parse_args(argv)
    if a.speed_only:
        speed(a.baseline, a.rounds)
        return 0
    config = SceneConfig(n_frames=a.frames, dropout_probability=a.dropout, moving_fraction=a.moving,
                         slow_fraction=a.slow, depth_noise_at_1m=a.noise)
    seeds = list(range(a.seed, a.seed + a.sequences))
    print(f"{a.sequences} sequences x {a.frames} frames at {config.fps:g} fps, seeds {seeds[0]}-{seeds[-1]}, "
          f"{config.n_objects[0]}-{config.n_objects[1]} objects, moving {a.moving:.0%} (slow share "
          f"{a.slow:.0%}: {config.slow_speed_range} m/s, else {config.fast_speed_range} m/s), missed "
          f"frames {a.dropout:.0%}, depth noise {a.noise * 1000:.1f} mm at 1 m, classifier "
          f"{'off' if a.no_classify else 'on'}")
    t0 = time.perf_counter()
    if a.cache is not None and a.cache.exists():
        with a.cache.open("rb") as f:
            sequences: list[list[FrameRecord]] = pickle.load(f)  # our own cache file
        print(f"detections read from {a.cache}")
    else:
        sequences = collect_all(config, seeds, classify=not a.no_classify, jobs=a.jobs)
        print(f"generated, segmented and matched in {time.perf_counter() - t0:.0f} s")
        if a.cache is not None:
            with a.cache.open("wb") as f:
                pickle.dump(sequences, f)
    settings = TrackerSettings()
    print(f"correct: static must be static; moving must be dynamic once it moved more than "
          f"epsilon + {DEFAULT_MARGIN_M * 100:g} cm from where first seen, at least "
          f"{DEFAULT_DELAY_FRAMES} frames after passing epsilon = {settings.epsilon_m * 100:g} cm")
    camera = make_tracker_factory(settings)
    ok = report("tracker, camera frame", score(sequences, lambda: camera("synthetic")))
    world = make_tracker_factory(dataclasses.replace(settings, coordinates=Coordinates.WORLD))
    ok &= report("tracker, world frame (poses passed)",
                 score(sequences, lambda: world("synthetic"), world=True))
    seed = make_tracker_factory(TrackerSettings(mode=TrackerMode.SEED))
    report("original rule (mode=seed)", score(sequences, lambda: seed("synthetic")), goals=False)
    speed(a.baseline, a.rounds)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
