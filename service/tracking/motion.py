"""The tracks' motion: a small Kalman filter on position and the static/dynamic decision, run
on every matched track of a frame at once (:class:`~service.tracking.tracks.TrackTable` rows).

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
subtracted (see :func:`update`).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from service.tracking.settings import TrackerSettings
from service.tracking.tracks import (
    UNKNOWN_CLASS,
    Measured,
    State,
    TrackTable,
    measurement_variance,
    row_norms,
    scalar_variance,
)

__all__ = ["UNKNOWN_CLASS", "Measured", "TrackTable", "decide", "measurement_variance", "predict",
           "update"]

F64 = NDArray[np.float64]
I64 = NDArray[np.int64]
B = NDArray[np.bool_]
SETTLE_SHARE = 0.5
"""Settling stops early once the displacement passes this share of the dynamic threshold."""
SIZE_GAIN = 0.3
"""Smoothing gain of a track's size (for the size cost)."""
STATIC, DYNAMIC = int(State.STATIC), int(State.DYNAMIC)
"""State codes as plain ints (numpy compares and stores them faster than enum members)."""


def predict(tracks: TrackTable, rows: I64, now: float) -> F64:
    """Positions of tracks ``rows`` predicted at clock ``now``."""
    return np.asarray(tracks.x[rows] + tracks.v[rows] * (now - tracks.t[rows])[:, None], np.float64)


def _predicted_cov(tracks: TrackTable, rows: I64, now: float, s: TrackerSettings) -> F64:
    """Covariances of tracks ``rows`` moved on to ``now`` (F P Fᵀ + Q per track)."""
    dt = np.maximum(0.0, now - tracks.t[rows])
    f = np.zeros((len(rows), 2, 2))
    f[:, 0, 0] = f[:, 1, 1] = 1.0
    f[:, 0, 1] = dt
    a2 = s.accel_sigma_m_s2 ** 2
    same = bool((dt == dt[0]).all())  # most tracks were seen a frame ago
    q = np.array([[[a2 * (d ** 4 / 4), a2 * (d ** 3 / 2)], [a2 * (d ** 3 / 2), a2 * d ** 2]]
                  for d in (dt[:1] if same else dt).tolist()], np.float64)
    return np.asarray(f @ tracks.cov[rows] @ f.transpose(0, 2, 1) + q, np.float64)


def update(tracks: TrackTable, rows: I64, m: Measured, now: float, s: TrackerSettings) -> B:
    """Correct tracks ``rows`` with their measurements ``m`` (row k with measurement k) taken
    at clock ``now``; whether each measurement was consistent.

    A measurement of inconsistent size only keeps the track alive (a dynamic track coasts on
    its velocity, a static one stays).  The track adopts the new segmentation at once if the
    region grew (a split object whole again), else after ``resegment_frames`` of them in a row:
    it jumps to the measurement and moves its settled point by the same jump, so a segmentation
    change is never taken for motion.  Within ``resegment_frames`` after, a measurement closer
    in size to the old segmentation undoes the adoption."""
    if not len(rows):
        return np.zeros(0, bool)
    cov = _predicted_cov(tracks, rows, now, s)
    noise = scalar_variance(m.depth, s)
    _maybe_undo(tracks, rows, m)
    gap = np.abs(m.log_size - tracks.log_size[rows])
    consistent = ~(np.isfinite(gap).all(axis=1) & (gap.sum(axis=1) > s.resegment_gap))
    pred = predict(tracks, rows, now)
    if consistent.all():
        _correct(tracks, rows, m, pred, cov, noise)
    else:
        ok, odd = np.flatnonzero(consistent), np.flatnonzero(~consistent)
        _correct(tracks, rows[ok], _take(m, ok), pred[ok], cov[ok], noise[ok])
        _inconsistent(tracks, rows[odd], _take(m, odd), pred[odd], cov[odd], noise[odd], s)
    tracks.t[rows] = now
    tracks.hits[rows] += 1
    tracks.misses[rows] = 0
    for r, name in zip(rows.tolist(), m.classes, strict=True):
        tracks.count_class(r, name)
    tracks.last_box[rows] = m.box
    tracks.last_depth[rows] = m.depth
    return np.asarray(consistent, bool)


def _take(m: Measured, k: I64) -> Measured:
    return Measured(m.z[k], m.depth[k], m.box[k], m.log_size[k], tuple(m.classes[i] for i in k.tolist()))


def _maybe_undo(tracks: TrackTable, rows: I64, m: Measured) -> None:
    """Back to the previous segmentation where a measurement is closer in size to it than to
    the adopted one (a flicker between two segmentations then never shifts the settled point)."""
    on = tracks.undo_on[rows]
    if not on.any():
        return
    r, ls = rows[on], m.log_size[on]
    back = (np.nansum(np.abs(ls - tracks.undo_size[r]), axis=1)
            < np.nansum(np.abs(ls - tracks.log_size[r]), axis=1))
    b, jump = r[back], tracks.undo_jump[r[back]]
    tracks.x[b] = tracks.x[b] - jump
    tracks.settled[b] = tracks.settled[b] - jump
    tracks.still_center[b] = tracks.still_center[b] - jump
    tracks.log_size[b] = tracks.undo_size[b]
    tracks.usual_wait[b] = 0
    tracks.undo_on[b] = False
    w = r[~back]
    tracks.undo_left[w] -= 1
    tracks.undo_on[w] = tracks.undo_left[w] > 0


def _correct(tracks: TrackTable, rows: I64, m: Measured, pred: F64, cov: F64, noise: F64) -> None:
    """The Kalman correction, and the sizes and usual boxes following ``m``."""
    if not len(rows):
        return
    tracks.odd[rows] = 0
    gain = cov[:, :, 0] / (cov[:, 0, 0] + noise)[:, None]
    r = m.z - pred
    tracks.x[rows] = pred + gain[:, 0:1] * r
    tracks.v[rows] = tracks.v[rows] + gain[:, 1:2] * r
    tracks.cov[rows] = cov - gain[:, :, None] * cov[:, None, 0, :]
    for k in np.flatnonzero(tracks.track_id[rows] < 0).tolist():
        tracks.measurements[int(rows[k])].append(m.z[k].copy())
    old_size = tracks.log_size[rows]
    fresh, old = np.isfinite(m.log_size), np.isfinite(old_size)
    tracks.log_size[rows] = np.where(fresh & old, old_size + SIZE_GAIN * (m.log_size - old_size),
                                     np.where(fresh, m.log_size, old_size))
    waiting = tracks.usual_wait[rows] > 0
    tracks.usual_wait[rows[waiting]] -= 1
    tracks.usual_box[rows[~waiting]] = m.box[~waiting]


def _inconsistent(tracks: TrackTable, rows: I64, m: Measured, pred: F64, cov: F64, noise: F64,
                  s: TrackerSettings) -> None:
    """Measurements of another segmentation: hold (or coast), or adopt them without motion."""
    if not len(rows):
        return
    tracks.odd[rows] += 1
    tracks.cov[rows] = cov
    dynamic = tracks.state[rows] == DYNAMIC
    tracks.x[rows[dynamic]] = pred[dynamic]
    grown = np.isfinite(m.log_size).all(axis=1) & ((m.log_size - tracks.log_size[rows]).sum(axis=1) > 0)
    adopt = np.flatnonzero(grown | (tracks.odd[rows] >= s.resegment_frames))
    if not len(adopt):
        return
    r, z, grown = rows[adopt], m.z[adopt], grown[adopt]
    jump = z - tracks.x[r]
    tracks.undo_on[r], tracks.undo_left[r] = True, s.resegment_frames
    tracks.undo_size[r], tracks.undo_jump[r] = tracks.log_size[r], jump
    tracks.x[r] = z
    tracks.cov[r, 0, 0], tracks.cov[r, 0, 1], tracks.cov[r, 1, 0] = noise[adopt], 0.0, 0.0
    tracks.settled[r] = tracks.settled[r] + jump
    tracks.still_center[r] = tracks.still_center[r] + jump
    tracks.log_size[r] = m.log_size[adopt]
    # a region that grew may be a merge with a neighbour: the usual box waits to see it last
    tracks.usual_wait[r[grown]] = s.resegment_frames
    tracks.usual_box[r[~grown]] = m.box[adopt[~grown]]
    tracks.odd[r] = 0
    for k in np.flatnonzero(tracks.track_id[r] < 0).tolist():
        tracks.measurements[int(r[k])] = [z[k].copy()]


def thresholds(tracks: TrackTable, rows: I64, depth: F64, s: TrackerSettings) -> F64:
    """The dynamic threshold of tracks ``rows`` at camera z-depths ``depth``: epsilon, or more
    where the noise of the displacement (filtered position minus settled mean) would come near it."""
    var = tracks.cov[rows, 0, 0] + scalar_variance(depth, s) / np.maximum(1, tracks.settle_n[rows])
    return np.asarray(np.maximum(s.epsilon_m, s.noise_sigmas * np.sqrt(var)), np.float64)


def decide(tracks: TrackTable, rows: I64, m: Measured, now: float, s: TrackerSettings) -> None:
    """Update the static/dynamic state of confirmed tracks ``rows`` after an update with the
    consistent measurements ``m`` (an inconsistent one, of another segmentation, neither
    settles nor counts towards dynamic: leave it out)."""
    if not len(rows):
        return
    moved = row_norms(tracks.x[rows] - tracks.still_center[rows]) > s.still_radius_m
    tracks.still_center[rows[moved]] = tracks.x[rows[moved]]
    tracks.still_since[rows[moved]] = now
    static = tracks.state[rows] == STATIC
    if static.all():
        _decide_static(tracks, rows, m, s)
        return
    _decide_static(tracks, rows[static], _take(m, np.flatnonzero(static)), s)
    dyn = rows[~static]
    still = dyn[now - tracks.still_since[dyn] >= s.still_time_s]
    tracks.state[still] = STATIC
    tracks.settled[still] = tracks.x[still]
    tracks.settle_n[still] = 1


def _decide_static(tracks: TrackTable, rows: I64, m: Measured, s: TrackerSettings) -> None:
    """Settle (while settling) and count updates beyond the threshold, static tracks ``rows``."""
    if not len(rows):
        return
    limit = thresholds(tracks, rows, m.depth, s)
    settling = tracks.settle_n[rows] < s.settle_frames
    if settling.any():  # still settling: average, unless it is leaving
        leaving = settling & (tracks.displacements(rows) > SETTLE_SHARE * limit)
        tracks.settle_n[rows[leaving]] = s.settle_frames
        k = np.flatnonzero(settling & ~leaving)
        r = rows[k]
        tracks.settle_n[r] += 1
        tracks.settled[r] = tracks.settled[r] + (m.z[k] - tracks.settled[r]) / tracks.settle_n[r][:, None]
    beyond = tracks.displacements(rows) > limit
    tracks.over[rows] = np.where(beyond, tracks.over[rows] + 1, 0)
    dynamic = rows[tracks.over[rows] >= s.dynamic_frames]
    tracks.state[dynamic] = DYNAMIC
    tracks.over[dynamic] = 0
