"""Tracking of each source's detections in 3D: ids, static or dynamic, speed, displacement.

:class:`Tracker` is what the pipeline needs of one source's tracker: called as
``tracker(detections, pose=frame.pose)``.  ``make_tracker_factory(settings)`` gives the
pipeline one per source: a :class:`MotionTracker` (3D tracking with a motion model, the
default) or a :class:`SeedTracker` (the original per-class rule, ``mode="seed"``); see
``docs/tracking.md``.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from service.detections import Detections
from service.tracking.seed import SeedTracker
from service.tracking.settings import Coordinates, TrackerMode, TrackerSettings, load_extrinsic
from service.tracking.tracker import MotionTracker

__all__ = ["Coordinates", "MotionTracker", "SeedTracker", "Tracker", "TrackerMode", "TrackerSettings",
           "load_extrinsic", "make_tracker_factory"]


class Tracker(Protocol):
    """One source's tracker, as the pipeline calls it (in frame order): the frame's detections
    (and camera pose) in, with ids, states, speeds and displacements filled out."""

    def __call__(self, det: Detections, *, pose: NDArray[np.float64] | None = None) -> Detections:
        """The frame's detections with ids, states, speeds and displacements filled."""
        ...


def make_tracker_factory(settings: TrackerSettings | None = None
                         ) -> Callable[[str], Tracker]:
    """A ``source -> tracker`` factory for :class:`service.pipeline.Pipeline`.

    The fixed extrinsic (if any) is loaded here, once, so a bad file fails at start-up.
    """
    s = settings or TrackerSettings()
    if s.mode is TrackerMode.SEED:
        def seed(source: str) -> Tracker:
            return SeedTracker(s, source=source)
        return seed
    extrinsic = s.fixed_extrinsic()

    def track(source: str) -> Tracker:
        return MotionTracker(s, source=source, extrinsic=extrinsic)
    return track
