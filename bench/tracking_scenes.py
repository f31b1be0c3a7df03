"""Hand-built detection sequences for timing the tracker and checking it frame by frame.

* :func:`crowd`: ``n`` objects on a table 0.5-1.5 m away, a third of them moving at 2-30 cm/s,
  with Kinect-like centre noise, size jitter, an occasional re-segmentation (a region that
  shrinks for a few frames), class flicker, a missed detection now and then and a region
  without depth: what the pipeline hands the tracker on a busy desk, at 15 fps.
* :func:`random_scene`: the scenes of ``tests/service/test_tracking_properties.py`` (a few
  objects that stand, drift or jump, come and go, irregular and repeated stamps), drawn from
  a seed instead of by hypothesis.

No randomness outside the seed given; the same seed gives the same detections.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from service.detections import Detections, MotionState

__all__ = ["crowd", "random_scene", "scene"]

FPS = 15.0
NS = 1_000_000_000
UNKNOWN = MotionState.UNKNOWN.value
CLASSES = ("apple", "cup", "box", "can", "unknown")
MOVING_SHARE = 1 / 3
SPEED_RANGE = (0.02, 0.3)
NOISE_AT_1M = 0.01
MISS_PROBABILITY = 0.03
NO_DEPTH_PROBABILITY = 0.01
FLICKER_PROBABILITY = 0.05
RESEGMENT_PROBABILITY = 0.02
RESEGMENT_FRAMES = 4
PX_PER_M = 500.0


def _detections(centers: NDArray[np.float64], sizes: NDArray[np.float64], boxes: NDArray[np.int32],
                classes: tuple[str, ...], stamp_ns: int, sequence: int) -> Detections:
    n = len(centers)
    with np.errstate(invalid="ignore"):
        return Detections(source="cam", sequence=sequence, stamp_ns=stamp_ns, boxes=boxes,
                          class_ids=np.zeros(n, np.int32), class_names=classes,
                          scores=np.ones(n, np.float32), centers=centers, sizes=sizes,
                          distances=np.linalg.norm(centers, axis=1), depths=centers[:, 2].copy(),
                          valid_depth=np.ones(n, np.float32), track_ids=np.zeros(n, np.int64),
                          states=(UNKNOWN,) * n, speeds=np.zeros(n), displacements=np.zeros(n))


def crowd(n: int, *, frames: int = 60, seed: int = 0) -> list[Detections]:
    """``frames`` frames of ``n`` objects (see the module docstring)."""
    rng = np.random.default_rng(seed)
    start = rng.uniform([-0.5, -0.2, 0.5], [0.5, 0.2, 1.5], (n, 3))
    moving = rng.random(n) < MOVING_SHARE
    heading = rng.normal(size=(n, 3)) * [1.0, 0.0, 1.0]
    heading /= np.maximum(np.linalg.norm(heading, axis=1, keepdims=True), 1e-9)
    velocity = heading * rng.uniform(*SPEED_RANGE, (n, 1)) * moving[:, None]
    size = rng.uniform(0.05, 0.2, (n, 3))
    classes = rng.choice(CLASSES, n)
    shrunk = np.zeros(n, np.int64)
    out: list[Detections] = []
    for k in range(frames):
        t = k / FPS
        truth = start + velocity * t
        z = truth[:, 2]
        sigma = NOISE_AT_1M * z * z
        c = truth + rng.normal(size=(n, 3)) * sigma[:, None]
        shrunk = np.where(shrunk > 0, shrunk - 1,
                          np.where(rng.random(n) < RESEGMENT_PROBABILITY, RESEGMENT_FRAMES, 0))
        scale = np.where(shrunk > 0, 0.5, 1.0)[:, None]
        s = size * scale * rng.normal(1.0, 0.03, (n, 3))
        c = c + (1.0 - scale) * size * [0.25, 0.0, 0.0]  # a part's centroid is off the whole's
        wh = s[:, :2] * PX_PER_M / z[:, None]
        xy = 320 + c[:, :2] * PX_PER_M / z[:, None] - wh / 2
        boxes = np.round(np.hstack([xy, wh])).astype(np.int32)
        names = np.where(rng.random(n) < FLICKER_PROBABILITY, rng.choice(CLASSES, n), classes)
        keep = np.flatnonzero(rng.random(n) >= MISS_PROBABILITY)
        c = c[keep]
        if len(keep) and rng.random() < NO_DEPTH_PROBABILITY * len(keep):
            c[rng.integers(len(keep))] = np.nan
        out.append(_detections(c, s[keep], boxes[keep], tuple(str(x) for x in names[keep]),
                               round(k * NS / FPS), k))
    return out


def random_scene(seed: int) -> list[Detections]:
    """One scene of the property tests' ``scenes`` strategy, its choices drawn from ``seed``."""
    rng = np.random.default_rng(seed)
    n_obj = int(rng.integers(1, 6))
    n_frames = int(rng.integers(1, 41))
    return scene(rng, n_obj=n_obj, n_frames=n_frames, speed=float(rng.choice([0.0, 0.05, 0.5])),
                 presence=float(rng.uniform(0.3, 1.0)))


def scene(rng: np.random.Generator, *, n_obj: int, n_frames: int, speed: float,
          presence: float) -> list[Detections]:
    """``n_obj`` objects 8 cm across that stand (``speed`` 0), drift or jump (m/s, normal
    velocities), each present in a frame with probability ``presence``, some without a centre,
    at irregular stamps (repeated ones too); ids not yet filled."""
    start = rng.uniform([-0.6, -0.3, 0.5], [0.6, 0.3, 3.0], (n_obj, 3))
    velocity = rng.normal(0, speed, (n_obj, 3))
    present = rng.random((n_frames, n_obj)) < presence
    classes = rng.choice(["apple", "cup", "unknown"], n_obj)
    frames, stamp = [], 0
    for k in range(n_frames):
        stamp += int(rng.choice([0, NS // FPS, 2 * NS // FPS, NS]))
        idx = np.flatnonzero(present[k])
        c = start[idx] + velocity[idx] * stamp / NS + rng.normal(0, 0.005, (len(idx), 3))
        if len(idx) and rng.random() < 0.2:
            c[rng.integers(len(idx))] = np.nan  # a region without depth
        boxes = np.array([[10 + 70 * i, 10, 40, 40] for i in idx], np.int32).reshape(-1, 4)
        frames.append(_detections(c, np.full((len(idx), 3), 0.08), boxes,
                                  tuple(str(x) for x in classes[idx]), stamp, k))
    return frames
