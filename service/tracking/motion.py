"""One track's state: a small Kalman filter on position and the static/dynamic decision.

The filter is constant velocity, the three axes independent with one shared 2x2 covariance:
process noise is white acceleration (``accel_sigma_m_s2``), measurement noise
``noise_floor_m² + (noise_at_1m_m · z²)²`` at camera depth z (Kinect-like, growing with z²),
so far objects are smoothed more.  The decision compares the filtered position with the point
the track *settled* at (the mean of its first ``settle_frames`` measurements):

* static → dynamic when ``|x - settled|`` exceeds the threshold on ``dynamic_frames``
  consecutive updates.  The threshold is ``epsilon_m``, raised to ``noise_sigmas`` sigmas of
  the displacement's noise (filter variance plus that of the settled mean) where that is more;
* dynamic → static when the filtered position has stayed within ``still_radius_m`` of one
  point for ``still_time_s``; the track then settles there again.

A region centroid also jumps when the segmentation changes (an object split, partly hidden or
whole again) though nothing moved.  Such a detection is told by its metric size: one whose
width and height differ from the track's by more than ``resegment_gap`` (log-ratio) neither
moves the track nor counts towards dynamic; a lasting change is adopted with its jump
subtracted (see :meth:`Track.update`).
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from models.metadata import UNKNOWN
from service.detections import MotionState
from service.tracking.settings import TrackerSettings

__all__ = ["Measurement", "Track", "measurement_variance"]

F64 = NDArray[np.float64]
UNKNOWN_CLASS = UNKNOWN
SETTLE_SHARE = 0.5
"""Settling stops early once the displacement passes this share of the dynamic threshold."""
SIZE_GAIN = 0.3
"""Smoothing gain of a track's size (for the size cost)."""
INITIAL_SPEED_SIGMAS = 2.0
"""The velocity prior of a new track: max_speed_m_s is this many sigmas."""


def measurement_variance(depth: float | F64, s: TrackerSettings) -> F64:
    """Per-axis variance (m²) of a detection's position at camera z-depth ``depth``."""
    z = np.nan_to_num(np.asarray(depth, np.float64), nan=0.0)
    return np.asarray(s.noise_floor_m ** 2 + (s.noise_at_1m_m * z * z) ** 2, np.float64)


@dataclass(frozen=True, slots=True)
class Measurement:
    """One detection as the tracker sees it."""

    z: F64
    """Position (tracker coordinates)."""
    depth: float
    """Camera z-depth (sets the noise)."""
    box: F64
    """2D box x, y, w, h."""
    log_size: F64
    """Log metric width and height (NaN where unknown)."""
    class_name: str


@dataclass(slots=True, eq=False)
class Track:
    """A tentative or confirmed track (mutable; owned by one tracker)."""

    x: F64
    """Filtered position (tracker coordinates)."""
    t: float
    """Tracker clock (s) of the last update."""
    last: Measurement
    """The latest matched measurement."""
    v: F64 = field(default_factory=lambda: np.zeros(3))
    """Filtered velocity (m/s)."""
    cov: F64 = field(default_factory=lambda: np.eye(2))
    """Per-axis covariance of (position, velocity)."""
    track_id: int = -1
    """Public id, -1 until confirmed."""
    hits: int = 1
    clean_hits: int = 0
    """Consecutive matches not suspected to be a fragment of another track."""
    misses: int = 0
    """Consecutive frames without a match."""
    classes: Counter[str] = field(default_factory=Counter)
    log_size: F64 = field(default_factory=lambda: np.full(2, np.nan))
    """Smoothed log metric width and height (for the size cost)."""
    usual_box: F64 = field(default_factory=lambda: np.zeros(4))
    """2D box of the object's usual segmentation: of the latest consistent measurement, but not
    within ``resegment_frames`` of a region that grew (which may be a merge with a neighbour)."""
    usual_wait: int = 0
    """Consistent measurements still to come before ``usual_box`` follows them again."""
    undo: tuple[F64, F64] | None = None
    """(size before, jump) of the latest adoption of a segmentation, while it can be undone."""
    undo_left: int = 0
    """Measurements left during which a return to the old segmentation undoes the adoption."""
    measurements: list[F64] = field(default_factory=list)
    """Raw positions while tentative (the settled point is their mean)."""
    state: MotionState = MotionState.UNKNOWN
    settled: F64 = field(default_factory=lambda: np.zeros(3))
    settle_n: int = 0
    """Measurements averaged into ``settled`` so far (up to ``settle_frames``)."""
    over: int = 0
    """Consecutive updates beyond the dynamic threshold."""
    still_center: F64 = field(default_factory=lambda: np.zeros(3))
    still_since: float = 0.0
    odd: int = 0
    """Consecutive matches of inconsistent size (a different segmentation)."""

    @classmethod
    def start(cls, m: Measurement, now: float, s: TrackerSettings) -> Track:
        """A tentative track at its first measurement."""
        v0 = s.max_speed_m_s / INITIAL_SPEED_SIGMAS
        cov = np.diag([float(measurement_variance(m.depth, s)), v0 * v0])
        track = cls(x=m.z.copy(), t=now, last=m, cov=cov, log_size=m.log_size.copy(),
                    usual_box=m.box.copy(), measurements=[m.z.copy()])
        track.classes[m.class_name] += 1
        return track

    @property
    def confirmed(self) -> bool:
        return self.track_id >= 0

    @property
    def label(self) -> str:
        """The most frequent known class seen (``unknown`` if none)."""
        known = [(n, c) for c, n in self.classes.items() if c != UNKNOWN_CLASS]
        return max(known)[1] if known else UNKNOWN_CLASS

    @property
    def displacement(self) -> float:
        """Distance of the filtered position from where the track settled."""
        return float(np.linalg.norm(self.x - self.settled))

    @property
    def speed(self) -> float:
        """Filtered speed (m/s)."""
        return float(np.linalg.norm(self.v))

    def predict(self, now: float) -> F64:
        """Position predicted at clock ``now``."""
        return self.x + self.v * (now - self.t)

    def consistent(self, m: Measurement, s: TrackerSettings) -> bool:
        """Whether ``m``'s metric size agrees with the track's (else its region grew or shrank:
        a different segmentation of the object, whose centroid jump is not motion)."""
        gap = np.abs(m.log_size - self.log_size)
        return not bool(np.isfinite(gap).all() and gap.sum() > s.resegment_gap)

    def update(self, m: Measurement, now: float, s: TrackerSettings) -> bool:
        """Correct with measurement ``m`` taken at clock ``now``; False if ``m`` was inconsistent.

        A measurement of inconsistent size only keeps the track alive (a dynamic track coasts
        on its velocity, a static one stays).  The track adopts the new segmentation at once if
        the region grew (a split object whole again), else after ``resegment_frames`` of them in
        a row: it jumps to the measurement and moves its settled point by the same jump, so a
        segmentation change is never taken for motion.  Within ``resegment_frames`` after, a
        measurement closer in size to the old segmentation undoes the adoption."""
        dt = max(0.0, now - self.t)
        f = np.array([[1.0, dt], [0.0, 1.0]])
        q = s.accel_sigma_m_s2 ** 2 * np.array([[dt ** 4 / 4, dt ** 3 / 2], [dt ** 3 / 2, dt ** 2]])
        cov = f @ self.cov @ f.T + q
        noise = float(measurement_variance(m.depth, s))
        self._maybe_undo(m)
        consistent = self.consistent(m, s)
        if consistent:
            self._correct(m, self.predict(now), cov, noise)
        else:
            self._inconsistent(m, self.predict(now), cov, noise, s)
        self.t = now
        self.hits += 1
        self.misses = 0
        self.classes[m.class_name] += 1
        self.last = m
        return consistent

    def _maybe_undo(self, m: Measurement) -> None:
        """Back to the previous segmentation if ``m`` is closer in size to it than to the adopted
        one (a flicker between two segmentations then never shifts the settled point)."""
        if self.undo is None:
            return
        old_size, jump = self.undo
        if np.nansum(np.abs(m.log_size - old_size)) < np.nansum(np.abs(m.log_size - self.log_size)):
            self.x = self.x - jump
            self.settled = self.settled - jump
            self.still_center = self.still_center - jump
            self.log_size = old_size
            self.usual_wait = 0
            self.undo = None
            return
        self.undo_left -= 1
        if self.undo_left <= 0:
            self.undo = None

    def _correct(self, m: Measurement, pred: F64, cov: F64, noise: float) -> None:
        """The Kalman correction, and the size and usual box following ``m``."""
        self.odd = 0
        gain = cov[:, 0] / (cov[0, 0] + noise)
        r = m.z - pred
        self.x = pred + gain[0] * r
        self.v = self.v + gain[1] * r
        self.cov = cov - np.outer(gain, cov[0])
        if not self.confirmed:
            self.measurements.append(m.z.copy())
        fresh, old = np.isfinite(m.log_size), np.isfinite(self.log_size)
        self.log_size = np.where(fresh & old, self.log_size + SIZE_GAIN * (m.log_size - self.log_size),
                                 np.where(fresh, m.log_size, self.log_size))
        if self.usual_wait:
            self.usual_wait -= 1
        else:
            self.usual_box = m.box.copy()

    def _inconsistent(self, m: Measurement, pred: F64, cov: F64, noise: float,
                      s: TrackerSettings) -> None:
        """A measurement of another segmentation: hold (or coast), or adopt it without motion."""
        self.odd += 1
        self.cov = cov
        if self.state is MotionState.DYNAMIC:
            self.x = pred
        grown = bool(np.isfinite(m.log_size).all() and (m.log_size - self.log_size).sum() > 0)
        if not grown and self.odd < s.resegment_frames:
            return
        jump = m.z - self.x
        self.undo, self.undo_left = (self.log_size.copy(), jump), s.resegment_frames
        self.x = m.z.copy()
        self.cov[0, 0], self.cov[0, 1], self.cov[1, 0] = noise, 0.0, 0.0
        self.settled = self.settled + jump
        self.still_center = self.still_center + jump
        self.log_size = m.log_size.copy()
        if grown:  # maybe a merge with a neighbour: the usual box waits to see it last
            self.usual_wait = s.resegment_frames
        else:
            self.usual_box = m.box.copy()
        self.odd = 0
        if not self.confirmed:
            self.measurements = [m.z.copy()]

    def confirm(self, track_id: int, now: float) -> None:
        """Give the track its id and let it settle at the mean of its measurements."""
        self.track_id = track_id
        self.state = MotionState.STATIC
        self.settled = np.mean(self.measurements, axis=0) if self.measurements else self.x.copy()
        self.settle_n = max(1, len(self.measurements))
        self.measurements = []
        self.still_center = self.x.copy()
        self.still_since = now

    def threshold(self, depth: float, s: TrackerSettings) -> float:
        """The dynamic threshold at camera z-depth ``depth``: epsilon, or more where the noise of
        the displacement (filtered position minus settled mean) would come near it."""
        var = float(self.cov[0, 0]) + float(measurement_variance(depth, s)) / max(1, self.settle_n)
        return max(s.epsilon_m, s.noise_sigmas * math.sqrt(var))

    def decide(self, m: Measurement, now: float, s: TrackerSettings, *, consistent: bool = True) -> None:
        """Update the static/dynamic state after an update with ``m`` (confirmed tracks); an
        inconsistent ``m`` (another segmentation) neither settles nor counts towards dynamic."""
        if not consistent:
            return
        if np.linalg.norm(self.x - self.still_center) > s.still_radius_m:
            self.still_center = self.x.copy()
            self.still_since = now
        if self.state is MotionState.STATIC:
            limit = self.threshold(m.depth, s)
            if self.settle_n < s.settle_frames:  # still settling: average, unless it is leaving
                if self.displacement > SETTLE_SHARE * limit:
                    self.settle_n = s.settle_frames
                else:
                    self.settle_n += 1
                    self.settled = self.settled + (m.z - self.settled) / self.settle_n
            self.over = self.over + 1 if self.displacement > limit else 0
            if self.over >= s.dynamic_frames:
                self.state = MotionState.DYNAMIC
                self.over = 0
        elif now - self.still_since >= s.still_time_s:
            self.state = MotionState.STATIC
            self.settled = self.x.copy()
            self.settle_n = 1
