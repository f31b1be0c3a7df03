"""The original static/dynamic rule, for reproducing old runs (``TrackerSettings(mode="seed")``).

Per class: each detection is paired with the nearest (in distance from the camera) of the
previous recognition of the same class — one-to-one, by ``linear_sum_assignment`` on the
distance change — and is ``dynamic`` when its distance changed by more than ``epsilon_m``
(5 cm), else ``static``.  A detection with no previous recognition of its class is ``static``
(nothing changed yet) and gets a new id; a paired one keeps its partner's id.  The previous
recognition of a class is the last frame that class was seen in.  Displacement is the
distance change, speed the change over the time between the two recognitions.  There is no
motion model, gating or world frame (distances do not depend on it): the pose is ignored.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import linear_sum_assignment

from segmentation.core.units import NS_PER_S
from service.detections import Detections, MotionState
from service.tracking.settings import TrackerMode, TrackerSettings

__all__ = ["SeedTracker"]

NO_TRACK = -1


@dataclass(frozen=True, slots=True)
class _Recognition:
    distances: NDArray[np.float64]
    ids: NDArray[np.int64]
    stamp_ns: int


class SeedTracker:
    """The original per-class distance-change rule, as a tracker of one source."""

    def __init__(self, settings: TrackerSettings | None = None, *, source: str = "") -> None:
        self.settings = settings or TrackerSettings(mode=TrackerMode.SEED)
        self.source = source
        self._last: dict[str, _Recognition] = {}
        self._next_id = 1

    def reset(self) -> None:
        """Forget every recognition (ids start again from 1)."""
        self._last = {}
        self._next_id = 1

    def __call__(self, det: Detections, *, pose: NDArray[np.float64] | None = None) -> Detections:
        """Label one frame (``pose`` is accepted for the common signature and ignored)."""
        s = self.settings
        n = len(det)
        ids = np.full(n, NO_TRACK, np.int64)
        states = [MotionState.UNKNOWN.value] * n
        speeds = np.full(n, np.nan)
        disp = np.full(n, np.nan)
        dist = np.asarray(det.distances, np.float64)
        for name in sorted(set(det.class_names)):
            rows = np.array([i for i in range(n) if det.class_names[i] == name
                             and np.isfinite(dist[i])], np.int64)
            if not len(rows):
                continue
            prev = self._last.get(name)
            pairs: dict[int, int] = {}
            if prev is not None:
                change = np.abs(dist[rows][:, None] - prev.distances[None, :])
                r, c = linear_sum_assignment(change)
                pairs = {int(rows[a]): int(b) for a, b in zip(r, c, strict=True)}
            for i in rows.tolist():
                if prev is not None and i in pairs:
                    j = pairs[i]
                    delta = abs(float(dist[i] - prev.distances[j]))
                    dt = (det.stamp_ns - prev.stamp_ns) / NS_PER_S
                    ids[i] = prev.ids[j]
                    states[i] = (MotionState.DYNAMIC if delta > s.epsilon_m else MotionState.STATIC).value
                    disp[i] = delta
                    speeds[i] = delta / dt if dt > 0 else delta / s.nominal_dt_s
                else:
                    ids[i] = self._next_id
                    self._next_id += 1
                    states[i] = MotionState.STATIC.value
                    disp[i] = 0.0
                    speeds[i] = 0.0
            self._last[name] = _Recognition(dist[rows].copy(), ids[rows].copy(), det.stamp_ns)
        return det.replace(track_ids=ids, states=tuple(states), speeds=speeds, displacements=disp)
