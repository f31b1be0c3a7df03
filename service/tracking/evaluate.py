"""Scoring a tracker against synthetic sequences with known motion.

:func:`collect` runs the real segmentation, measurement (and optionally the classifier) on
generated sequences and matches each detection to a truth object by mask IoU
(:func:`segmentation.evaluate.score_frame`); :func:`score` replays those detections through
a tracker and counts, over *confirmed object-frames* (a detection matched to a truth object
whose track is confirmed, i.e. state not "unknown"):

* **state accuracy** — a truly static object must be "static"; a truly moving object must be
  "dynamic" once it has moved more than ``epsilon + margin_m`` from where it was first seen
  *and* at least ``delay_frames`` frames have passed since it first moved more than
  ``epsilon``; before that either state is correct;
* **static reported dynamic** — confirmed object-frames of a truly static object reported
  "dynamic" (must be zero);
* **id switches** — a truth object's confirmed track id differing from its previous one.

Frames flagged ``dropped`` in the truth are not given to the tracker (missed frames).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from segmentation.evaluate import score_frame
from segmentation.synthetic import SceneConfig, generate_sequence
from service.detections import Detections, MotionState

__all__ = ["FrameRecord", "TrackingScore", "collect", "collect_sequence", "score"]

DEFAULT_EPSILON_M = 0.05
"""The static/dynamic threshold the truth is judged against (the original's 5 cm)."""
DEFAULT_MARGIN_M = 0.02
"""Extra truth displacement beyond epsilon before "dynamic" is required (detection delay)."""
DEFAULT_DELAY_FRAMES = 5
"""Frames after first passing epsilon before "dynamic" is required (detection delay)."""
PER_MILLE = 1000.0


@dataclass(frozen=True, slots=True)
class FrameRecord:
    """One generated frame's detections and what the truth says about each of them.

    truth_ids: (n,) truth object id of each detection, -1 when it matched none;
    moved_m: (n,) how far that truth object has moved (world frame) from where it was first
    seen, NaN when unmatched; moving: (n,) whether it moves in the sequence; pose: the camera
    pose (camera-to-world); dropped: a missed frame (not given to the tracker).
    """

    detections: Detections
    truth_ids: NDArray[np.int64]
    moved_m: NDArray[np.float64]
    moving: NDArray[np.bool_]
    pose: NDArray[np.float64]
    dropped: bool


Runner = Callable[..., Detections]


def collect_sequence(config: SceneConfig, *, seed: int, classify: bool = False) -> list[FrameRecord]:
    """Detections of one generated sequence (real segmentation and measurement), matched to truth."""
    from service.pipeline import Pipeline, PipelineSettings  # heavy: the model runtime

    pipe = Pipeline(PipelineSettings(classify=classify))
    first_seen: dict[int, NDArray[np.float64]] = {}
    out: list[FrameRecord] = []
    for frame, truth in generate_sequence(config, seed=seed):
        prep = pipe.prepare(frame)
        det = pipe.finish(prep)
        match = score_frame(prep.regions.labels, len(prep.regions), truth.labels, truth.n)
        for k, oid in enumerate(truth.ids.tolist()):
            first_seen.setdefault(int(oid), np.array(truth.center_world[k], np.float64))
        ids = np.full(len(det), -1, np.int64)
        moved = np.full(len(det), np.nan)
        moving = np.zeros(len(det), bool)
        for r, c in zip(match.matched_pred.tolist(), match.matched_truth.tolist(), strict=True):
            oid = int(truth.ids[c])
            ids[r] = oid
            moved[r] = float(np.linalg.norm(truth.center_world[c] - first_seen[oid]))
            moving[r] = bool(truth.moving[c])
        out.append(FrameRecord(det, ids, moved, moving, np.array(truth.camera_pose), truth.dropped))
    return out


def collect(config: SceneConfig, seeds: Iterable[int], *, classify: bool = False
            ) -> list[list[FrameRecord]]:
    """:func:`collect_sequence` for every seed."""
    return [collect_sequence(config, seed=s, classify=classify) for s in seeds]


@dataclass(slots=True)
class TrackingScore:
    """Totals of :func:`score` (see the module docstring for the definitions)."""

    object_frames: int = 0
    """Detections matched to a truth object, on frames given to the tracker."""
    confirmed: int = 0
    """Of those, with a confirmed track."""
    correct: int = 0
    static_frames: int = 0
    static_reported_dynamic: int = 0
    moving_frames: int = 0
    moving_required_dynamic: int = 0
    moving_missed: int = 0
    id_switches: int = 0
    truth_objects: int = 0
    frames: int = 0
    track_ms: list[float] = field(default_factory=list)

    @property
    def accuracy(self) -> float:
        """Share of confirmed object-frames whose state is correct."""
        return self.correct / max(1, self.confirmed)

    @property
    def switches_per_1000(self) -> float:
        """Id switches per 1,000 confirmed object-frames."""
        return PER_MILLE * self.id_switches / max(1, self.confirmed)

    def summary(self) -> dict[str, float]:
        ms = np.asarray(self.track_ms) if self.track_ms else np.zeros(1)
        return {
            "frames": self.frames, "truth_objects": self.truth_objects,
            "object_frames": self.object_frames, "confirmed_object_frames": self.confirmed,
            "state_accuracy": self.accuracy,
            "static_reported_dynamic": self.static_reported_dynamic,
            "moving_frames_requiring_dynamic": self.moving_required_dynamic,
            "moving_missed": self.moving_missed,
            "id_switches": self.id_switches, "id_switches_per_1000": self.switches_per_1000,
            "track_ms_mean": float(ms.mean()), "track_ms_p99": float(np.percentile(ms, 99)),
            "track_ms_max": float(ms.max()),
        }


def _passed_epsilon(seq: Sequence[FrameRecord], epsilon: float) -> dict[int, int]:
    """Frame index at which each truth object first moved more than ``epsilon``."""
    first: dict[int, int] = {}
    for k, rec in enumerate(seq):
        for oid, moved in zip(rec.truth_ids.tolist(), rec.moved_m.tolist(), strict=True):
            if oid >= 0 and moved > epsilon and oid not in first:
                first[oid] = k
    return first


def score(sequences: Iterable[Sequence[FrameRecord]], make_tracker: Callable[[], Runner], *,
          world: bool = False, epsilon: float = DEFAULT_EPSILON_M, margin_m: float = DEFAULT_MARGIN_M,
          delay_frames: int = DEFAULT_DELAY_FRAMES, into: TrackingScore | None = None) -> TrackingScore:
    """Replay each sequence through a fresh tracker (with ``pose=`` when ``world``) and count."""
    total = into if into is not None else TrackingScore()
    for seq in sequences:
        tracker = make_tracker()
        passed = _passed_epsilon(seq, epsilon)
        last_id: dict[int, int] = {}
        seen: set[int] = set()
        for k, rec in enumerate(seq):
            seen.update(int(i) for i in rec.truth_ids.tolist() if i >= 0)
            if rec.dropped:
                continue
            t0 = time.perf_counter()
            out = tracker(rec.detections, pose=rec.pose) if world else tracker(rec.detections)
            total.track_ms.append((time.perf_counter() - t0) * PER_MILLE)
            total.frames += 1
            for i, oid in enumerate(rec.truth_ids.tolist()):
                if oid < 0:
                    continue
                total.object_frames += 1
                state = out.states[i]
                if state == MotionState.UNKNOWN.value:
                    continue
                total.confirmed += 1
                tid = int(out.track_ids[i])
                if oid in last_id and last_id[oid] != tid:
                    total.id_switches += 1
                last_id[oid] = tid
                dynamic = state == MotionState.DYNAMIC.value
                if not rec.moving[i]:
                    total.static_frames += 1
                    total.static_reported_dynamic += int(dynamic)
                    total.correct += int(not dynamic)
                    continue
                total.moving_frames += 1
                required = (rec.moved_m[i] > epsilon + margin_m and oid in passed
                            and k >= passed[oid] + delay_frames)
                total.moving_required_dynamic += int(required)
                ok = dynamic or not required
                total.moving_missed += int(not ok)
                total.correct += int(ok)
        total.truth_objects += len(seen)
    return total
