"""The stages in order: segment, measure, classify, (track), as one callable per frame.

``Pipeline.prepare`` does the pixel work (segmentation, measurement, crops) and
``Pipeline.finish`` the model work (classification, tracking), so a runtime can overlap
the two on different frames, and prepare several frames of one source at once (each starts
from the newest segmentation prior kept when it starts, see :meth:`Pipeline.prepare`);
``Pipeline.__call__`` does both.  Stages never mutate their
inputs; every stage's time is reported in ``Detections.timings_ms``.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from models.classifier import Classifier, ClassifierSettings
from models.metadata import UNKNOWN
from segmentation.frame import Frame
from segmentation.measure import Measurements, MeasureSettings, measure
from segmentation.regions import Regions
from segmentation.segment import Segmenter, SegmentSettings, SourcePrior
from service.crop_memory import CropMemory, CropMemorySettings
from service.detections import Detections, MotionState
from service.tracking import Tracker, TrackerSettings, make_tracker_factory

__all__ = ["Pipeline", "PipelineSettings", "Prepared"]


@dataclass(frozen=True, slots=True, kw_only=True)
class PipelineSettings:
    """Everything the per-frame pipeline needs."""

    segment: SegmentSettings = field(default_factory=SegmentSettings)
    measure: MeasureSettings = field(default_factory=MeasureSettings)
    classifier: ClassifierSettings = field(default_factory=ClassifierSettings)
    classify: bool = True
    """Run the CNN on each crop; off gives class "unknown" and saves the model's time."""
    track: bool = True
    """Track objects per source (ids, static/dynamic, speed); off gives per-frame indices."""
    tracker: TrackerSettings = field(default_factory=TrackerSettings)
    reuse: CropMemorySettings = field(default_factory=CropMemorySettings)
    """Reuse the class of a crop unchanged since the source's last frame (a still object)
    instead of running the network on it again (:mod:`service.crop_memory`)."""


@dataclass(frozen=True, slots=True)
class Prepared:
    """The pixel half of a frame's work, handed to the model half."""

    frame: Frame
    regions: Regions
    measurements: Measurements
    crops: NDArray[np.uint8]
    """(n, S, S, 3) uint8 BGR: each region's crop cut at the classifier's input side (S is 0
    without a classifier)."""
    timings_ms: dict[str, float]


def _ms(t0: float) -> float:
    return (time.perf_counter() - t0) * 1000.0


class Pipeline:
    """Frames in, :class:`Detections` out.  Thread-safe across sources (one lock per source)."""

    def __init__(self, settings: PipelineSettings | None = None, *,
                 classifier: Classifier | None = None,
                 tracker_factory: Callable[[str], Tracker] | None = None) -> None:
        self.settings = settings or PipelineSettings()
        self.classifier = classifier
        if self.classifier is None and self.settings.classify:
            self.classifier = Classifier.from_settings(self.settings.classifier)
        self._segmenter = Segmenter(self.settings.segment)
        if tracker_factory is None and self.settings.track:
            tracker_factory = make_tracker_factory(self.settings.tracker)
        self._tracker_factory = tracker_factory
        self._trackers: dict[str, Tracker] = {}
        self._memory = CropMemory(self.settings.reuse)
        self._lock = threading.Lock()
        self._local = threading.local()  # each thread's own Segmenter, for one frame at a time
        self._jobs = 0  # prepares started; a source's prior is kept only over an earlier one's
        self._kept: dict[str, int] = {}  # the job whose prior each source's next frame takes

    @property
    def model_card(self) -> dict[str, object]:
        """What the loaded model says about itself (empty without a model)."""
        if self.classifier is None:
            return {}
        m = self.classifier.metadata
        return {"path": str(self.classifier.path), "architecture": m.arch,
                "classes": list(m.class_names), "input_size": m.input_size,
                "dataset_fingerprint": m.dataset_fingerprint, "metrics": dict(m.metrics),
                "software_version": m.software_version,
                "open_set": m.open_set.to_dict() if m.open_set is not None else None,
                "threshold": self.classifier.min_confidence}

    @property
    def segmenter(self) -> Segmenter:
        """The segmenter, which keeps each source's prior (support plane, wall decision)."""
        return self._segmenter

    def prepare(self, frame: Frame) -> Prepared:
        """Segmentation, measurement and crops of ``frame``.

        Thread-safe, also for frames of one source at once: each frame starts from the newest
        prior (support plane, wall decision) in :attr:`segmenter` when it starts (its
        predecessor's unless that one is still being prepared, then the one before: each frame
        checks the plane before reusing it) and leaves its own there unless a frame that
        started later already did.  One at a time, as before: each frame its predecessor's."""
        t0 = time.perf_counter()
        regions = self._segment(frame)
        t_seg = _ms(t0)
        t1 = time.perf_counter()
        m = measure(frame, regions, settings=self.settings.measure, with_extent=True)
        t_meas = _ms(t1)
        t2 = time.perf_counter()
        crops = (self.classifier.crops(frame.bgr(), regions) if self.classifier is not None
                 else np.zeros((0, 0, 0, 3), np.uint8))
        return Prepared(frame, regions, m, crops,
                        {"segment": t_seg, "measure": t_meas, "crop": _ms(t2)})

    def _segment(self, frame: Frame) -> Regions:
        """``frame``'s regions by this thread's Segmenter, from and into :attr:`segmenter`'s
        prior of the source (see :meth:`prepare`)."""
        src = frame.source
        with self._lock:
            self._jobs += 1
            job = self._jobs
            prior: SourcePrior | None = self._segmenter.prior(src)
        seg: Segmenter | None = getattr(self._local, "segmenter", None)
        if seg is None:
            seg = self._local.segmenter = Segmenter(self._segmenter.settings)
        seg.restore(src, prior)
        try:
            regions = seg(frame)
            with self._lock:
                if job > self._kept.get(src, 0):
                    self._kept[src] = job
                    self._segmenter.restore(src, seg.prior(src))
        finally:
            seg.reset(src)  # the prior lives in self._segmenter between frames
        return regions

    def finish(self, prepared: Prepared) -> Detections:
        """Classification (and tracking, when a tracker factory is set) of prepared work."""
        f, regions, m = prepared.frame, prepared.regions, prepared.measurements
        n = len(regions)
        timings = dict(prepared.timings_ms)
        t0 = time.perf_counter()
        if self.classifier is not None and n:
            class_ids, names, scores = self._classify(self.classifier, f.source, regions.boxes,
                                                      prepared.crops)
        else:
            class_ids = np.full(n, -1, np.int32)
            names = (UNKNOWN,) * n
            scores = np.zeros(n, np.float32)
        timings["classify"] = _ms(t0)
        extent = m.extent_m if m.extent_m is not None else np.full((n, 3), np.nan)
        det = Detections(
            source=f.source, sequence=f.sequence, stamp_ns=f.timestamp_ns,
            boxes=np.array(regions.boxes, np.int32), class_ids=class_ids, class_names=names,
            scores=scores, centers=np.array(m.xyz_m, np.float64), sizes=np.array(extent, np.float64),
            distances=np.array(m.distance_m, np.float64), depths=np.array(m.depth_m, np.float64),
            valid_depth=np.array(regions.valid_depth, np.float32), track_ids=np.arange(n, dtype=np.int64),
            states=(MotionState.UNKNOWN.value,) * n, speeds=np.full(n, np.nan),
            displacements=np.full(n, np.nan), timings_ms=timings)
        if self._tracker_factory is not None:
            t1 = time.perf_counter()
            with self._lock:
                tracker = self._trackers.get(f.source)
                if tracker is None:
                    tracker = self._trackers[f.source] = self._tracker_factory(f.source)
            det = tracker(det, pose=f.pose)
            timings["track"] = _ms(t1)
        timings["total"] = sum(v for k, v in timings.items() if k != "total")
        return det.replace(timings_ms=timings)

    def _classify(self, classifier: Classifier, source: str, boxes: NDArray[np.int32],
                  crops: NDArray[np.uint8]) -> tuple[NDArray[np.int32], tuple[str, ...], NDArray[np.float32]]:
        """Class ids, names and scores of ``crops``: the network for the crops that changed
        since the source's last frame, the remembered answer for the others."""
        recalled = self._memory.recall(source, boxes, crops)
        class_ids = recalled.class_ids.copy()
        names = list(recalled.names)
        scores = recalled.scores.copy()
        todo = recalled.missing
        if len(todo):
            c = classifier.classify(crops if len(todo) == len(crops) else crops[todo])
            class_ids[todo] = c.indices.astype(np.int32)
            scores[todo] = c.confidences.astype(np.float32)
            for i, label in zip(todo.tolist(), c.labels, strict=True):
                names[i] = str(label)
        self._memory.remember(source, boxes, recalled, class_ids, tuple(names), scores)
        return class_ids, tuple(names), scores

    @property
    def tracked_sources(self) -> tuple[str, ...]:
        """Sources with a tracker (one per source seen, until forgotten)."""
        with self._lock:
            return tuple(self._trackers)

    def forget(self, source: str) -> None:
        """Drop ``source``'s tracker (a later frame of it starts new tracks)."""
        with self._lock:
            self._trackers.pop(source, None)
            self._kept.pop(source, None)
        self._memory.forget(source)

    def __call__(self, frame: Frame) -> Detections:
        return self.finish(self.prepare(frame))
