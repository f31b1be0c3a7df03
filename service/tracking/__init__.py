"""Tracking of each source's detections in 3D: ids, static or dynamic, speed, displacement.

``make_tracker_factory(settings)`` gives the pipeline one tracker per source:
:class:`Tracker` (3D tracking with a motion model, the default) or :class:`SeedTracker` (the
original per-class rule, ``mode="seed"``).  Both are called as
``tracker(detections, pose=frame.pose)``; see ``docs/tracking.md``.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from service.detections import Detections
from service.tracking.seed import SeedTracker
from service.tracking.settings import Coordinates, TrackerMode, TrackerSettings, load_extrinsic
from service.tracking.tracker import Tracker

__all__ = ["Coordinates", "SeedTracker", "SourceTracker", "Tracker", "TrackerMode", "TrackerSettings",
           "load_extrinsic", "make_tracker_factory"]


class SourceTracker(Protocol):
    """What the factory returns: one source's tracker (called in frame order)."""

    def __call__(self, det: Detections, *, pose: NDArray[np.float64] | None = None) -> Detections:
        """The frame's detections with ids, states, speeds and displacements filled."""
        ...

    def reset(self) -> None:
        """Forget every track."""
        ...


def make_tracker_factory(settings: TrackerSettings | None = None
                         ) -> Callable[[str], SourceTracker]:
    """A ``source -> tracker`` factory for :class:`service.pipeline.Pipeline`.

    The fixed extrinsic (if any) is loaded here, once, so a bad file fails at start-up.
    """
    s = settings or TrackerSettings()
    if s.mode is TrackerMode.SEED:
        def seed(source: str) -> SourceTracker:
            return SeedTracker(s, source=source)
        return seed
    extrinsic = s.fixed_extrinsic()

    def track(source: str) -> SourceTracker:
        return Tracker(s, source=source, extrinsic=extrinsic)
    return track
