"""3D multi-object tracking of one source's detections.

Each call takes one frame's :class:`~service.detections.Detections` (in order) and returns
them with ``track_ids``, ``states``, ``speeds`` and ``displacements`` filled:

1. positions: camera-frame centres, or in world mode world-frame ones through the pose of the
   call (else the fixed extrinsic); output centres (and axis-aligned sizes) follow;
2. prediction: every track moves on with its filtered velocity to the frame's time (from
   ``stamp_ns``; ``nominal_dt_s`` when stamps do not advance);
3. association: cost = 3D distance to the prediction, plus ``class_penalty_m`` when classes
   differ (``unknown`` matches anything) and ``size_penalty_m`` per unit log-ratio of metric
   width and height; a pair is allowed only within the gate ``max(gate_m, noise_sigmas ·
   sigma(z)) + min((speed + speed_margin_m_s) · time unseen, max_jump_m)``; costs are in units
   of the pair's gate, plus ``lost_cost`` per ``max_lost_s`` unseen, and leaving a track and a
   detection unmatched costs ``1 + miss_cost``; optimal assignment by
   ``scipy.optimize.linear_sum_assignment`` (minimum total cost, not most pairs), confirmed
   tracks first, then tentative ones;
4. update: Kalman filter and the static/dynamic decision (:mod:`service.tracking.motion`);
5. lifecycle: unmatched detections start tentative tracks; a track is confirmed (and gets the
   next id, from 1) after ``confirm_hits`` matches (``fragment_confirm_hits`` when its box lies
   inside a confirmed track's at a similar depth: a likely fragment of a split object);
   tentative tracks die after ``tentative_max_misses`` misses, confirmed ones after
   ``max_lost_s`` unseen (so a missed frame or a brief occlusion keeps the id), or at once when
   they go unseen while their box lies inside an older track's detection at a similar depth
   (a duplicate born of a fragment).

Detections without a confirmed track (tentative, or without a finite centre) come back with
``track_id`` -1, state ``unknown`` and NaN speed and displacement.
"""

from __future__ import annotations

import logging

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import linear_sum_assignment

from segmentation.core.units import NS_PER_S
from service.detections import Detections, MotionState
from service.tracking.motion import UNKNOWN_CLASS, Measurement, Track, measurement_variance
from service.tracking.settings import Coordinates, TrackerSettings, check_pose

__all__ = ["MotionTracker"]

F64 = NDArray[np.float64]
NO_TRACK = -1
INFEASIBLE = 1e9
"""Cost of a pair outside the gate (never chosen when a feasible pair exists)."""

log = logging.getLogger(__name__)


class MotionTracker:
    """3D tracks of one source, each with a motion model (a :class:`~service.tracking.Tracker`).
    Not thread-safe: one tracker per source, called in frame order."""

    def __init__(self, settings: TrackerSettings | None = None, *, source: str = "",
                 extrinsic: NDArray[np.float64] | None = None) -> None:
        """``extrinsic`` overrides the settings' fixed extrinsic (already loaded, e.g. by the factory)."""
        self.settings = settings or TrackerSettings()
        self.source = source
        self.extrinsic = (check_pose(extrinsic, "extrinsic") if extrinsic is not None
                          else self.settings.fixed_extrinsic())
        self.tracks: list[Track] = []
        self._next_id = 1
        self._clock = 0.0
        self._last_stamp: int | None = None
        self._warned = False

    def reset(self) -> None:
        """Forget every track (ids start again from 1)."""
        self.tracks = []
        self._next_id = 1
        self._clock = 0.0
        self._last_stamp = None

    @property
    def n_confirmed(self) -> int:
        """Confirmed tracks alive (seen or lost)."""
        return sum(t.confirmed for t in self.tracks)

    def _advance(self, stamp_ns: int) -> float:
        """Move the clock to ``stamp_ns`` and return it."""
        s = self.settings
        if self._last_stamp is not None:
            dt = (stamp_ns - self._last_stamp) / NS_PER_S
            self._clock += dt if dt > 0 else s.nominal_dt_s
        self._last_stamp = stamp_ns
        return self._clock

    def _pose(self, pose: NDArray[np.float64] | None) -> F64 | None:
        if self.settings.coordinates is Coordinates.CAMERA:
            return None
        if pose is not None:
            return check_pose(pose)
        return self.extrinsic

    def __call__(self, det: Detections, *, pose: NDArray[np.float64] | None = None) -> Detections:
        """Track one frame; ``pose`` is the camera-to-world matrix of the frame (world mode)."""
        s = self.settings
        world = self._pose(pose)
        if s.coordinates is Coordinates.WORLD and world is None:
            if not self._warned:
                log.warning("tracker %s: world coordinates but no pose and no extrinsic; "
                            "frames are passed through untracked", self.source or "?")
                self._warned = True
            return _untracked(det)
        now = self._advance(det.stamp_ns)
        centers = np.array(det.centers, np.float64)
        if world is not None:
            centers = centers @ world[:3, :3].T + world[:3, 3]
        obs = _Observations(det, centers)
        owner, free = self._match(obs, now)
        self._step(obs, owner, free, now)
        return self._output(det, owner, centers if world is not None else None, world)

    def _match(self, obs: _Observations, now: float) -> tuple[dict[int, Track], NDArray[np.int64]]:
        """Detection index -> matched track, and the detections left over."""
        owner: dict[int, Track] = {}
        free = np.flatnonzero(np.isfinite(obs.centers).all(axis=1))
        for tracks in self._stages():
            pairs = self._associate(tracks, obs, free, now)
            for ti, di in pairs:
                owner[int(free[di])] = tracks[ti]
            taken = {di for _, di in pairs}
            free = np.array([d for k, d in enumerate(free.tolist()) if k not in taken], np.int64)
        return owner, free

    def _step(self, obs: _Observations, owner: dict[int, Track], free: NDArray[np.int64],
              now: float) -> None:
        """Update matched tracks, retire dead ones, start new ones, confirm and decide;
        ``owner`` gains the new tentative tracks."""
        s = self.settings
        before = [t.last for t in self.tracks if t.confirmed]
        absorbed = self._absorbed(obs, owner)
        meas = {i: obs.measurement(i) for i in [*owner, *free.tolist()]}
        consistent = {i: track.update(meas[i], now, s) for i, track in owner.items()}
        matched = {id(t) for t in owner.values()}
        survivors: list[Track] = []
        for track in self.tracks:
            if id(track) in absorbed:
                continue
            if id(track) not in matched:
                track.misses += 1
                dead = (now - track.t > s.max_lost_s if track.confirmed
                        else track.misses > s.tentative_max_misses)
                if dead:
                    continue
            survivors.append(track)
        for i in free.tolist():
            owner[i] = Track.start(meas[i], now, s)
            survivors.append(owner[i])
        self.tracks = survivors
        for i, track in owner.items():
            if track.confirmed:
                track.decide(meas[i], now, s, consistent=consistent.get(i, True))
        # largest first, so a fragment confirmed in the same frame as its whole is suspected
        tentative = sorted(((i, t) for i, t in owner.items() if not t.confirmed),
                           key=lambda it: -float(obs.boxes[it[0], 2] * obs.boxes[it[0], 3]))
        for i, track in tentative:
            refs = [*before, *(t.last for t in owner.values() if t.confirmed)]
            track.clean_hits = 0 if self._fragment(meas[i], refs) else track.clean_hits + 1
            if track.clean_hits >= s.confirm_hits or track.hits >= s.fragment_confirm_hits:
                track.confirm(self._next_id, now)
                self._next_id += 1

    def _stages(self) -> list[list[Track]]:
        """Tracks in association order: confirmed ones, then tentative ones."""
        return [[t for t in self.tracks if t.confirmed], [t for t in self.tracks if not t.confirmed]]

    def _fragment(self, m: Measurement, refs: list[Measurement]) -> bool:
        """Whether ``m`` lies inside one of the boxes ``refs`` (confirmed tracks' last and
        current detections) at a similar depth: a likely fragment of a split object."""
        if not refs:
            return False
        inside = self._contained(m.box[None, :], np.array([m.depth]), np.array([r.box for r in refs]),
                                 np.array([r.depth for r in refs]))
        return bool(inside.any())

    def _absorbed(self, obs: _Observations, owner: dict[int, Track]) -> set[int]:
        """Confirmed tracks unmatched since this frame whose last box lies, at a similar depth,
        inside both this frame's box and the usual box of an older confirmed track (so a
        neighbour merged into one region for a while is spared): duplicates born of a fragment
        (by ``id``).  Called after association, before the updates."""
        matched = {id(t) for t in owner.values()}
        lost = [t for t in self.tracks if t.confirmed and t.misses == 0 and id(t) not in matched]
        seen = [(i, t) for i, t in owner.items() if t.confirmed]
        if not lost or not seen:
            return set()
        boxes = np.array([t.last.box for t in lost])
        depths = np.array([t.last.depth for t in lost])
        rows = np.array([i for i, _ in seen], np.int64)
        inside = self._contained(boxes, depths, obs.boxes[rows], obs.depths[rows])
        inside &= self._contained(boxes, depths, np.array([t.usual_box for _, t in seen]),
                                  np.array([t.last.depth for _, t in seen]))
        older = np.array([t.hits for _, t in seen])[None, :] > np.array([t.hits for t in lost])[:, None]
        hit = np.asarray((inside & older).any(axis=1), bool)
        return {id(t) for t, h in zip(lost, hit.tolist(), strict=True) if h}

    def _contained(self, boxes: F64, depths: F64, ref_boxes: F64, ref_depths: F64
                   ) -> NDArray[np.bool_]:
        """(n, m): box i lies ``fragment_inside`` inside reference box j, at a similar depth."""
        s = self.settings
        b, r = boxes, ref_boxes
        iw = np.minimum(b[:, None, 0] + b[:, None, 2], r[None, :, 0] + r[None, :, 2]) \
            - np.maximum(b[:, None, 0], r[None, :, 0])
        ih = np.minimum(b[:, None, 1] + b[:, None, 3], r[None, :, 1] + r[None, :, 3]) \
            - np.maximum(b[:, None, 1], r[None, :, 1])
        share = np.clip(iw, 0, None) * np.clip(ih, 0, None) / np.maximum(b[:, 2:3] * b[:, 3:4], 1.0)
        near = np.abs(depths[:, None] - ref_depths[None, :]) <= s.fragment_depth_m
        return np.asarray((share >= s.fragment_inside) & near)

    def _associate(self, tracks: list[Track], obs: _Observations, rows: NDArray[np.int64], now: float
                   ) -> list[tuple[int, int]]:
        """Optimal (track index, index into ``rows``) pairs within the gate."""
        if not tracks or not len(rows):
            return []
        s = self.settings
        z = obs.centers[rows]
        pred = np.array([t.predict(now) for t in tracks])
        dist = np.linalg.norm(pred[:, None, :] - z[None, :, :], axis=2)
        unseen = np.array([now - t.t for t in tracks])
        speed = np.minimum([t.speed for t in tracks], s.max_speed_m_s)
        jump = np.minimum((speed + s.speed_margin_m_s) * unseen, s.max_jump_m)
        slack = np.maximum(s.gate_m, s.noise_sigmas * np.sqrt(measurement_variance(obs.depths[rows], s)))
        gate = jump[:, None] + slack[None, :]
        labels = [t.label for t in tracks]
        classes = [obs.classes[i] for i in rows.tolist()]
        differ = np.array([[a != UNKNOWN_CLASS and b != UNKNOWN_CLASS and a != b for b in classes]
                           for a in labels], bool)
        size_gap = np.abs(np.array([t.log_size for t in tracks])[:, None, :] - obs.log_sizes[rows][None])
        penalty = s.class_penalty_m * differ + s.size_penalty_m * np.nansum(size_gap, axis=2)
        ok = dist <= gate
        # cost in gates; leaving a track and a detection both unmatched costs 1 + miss_cost, so
        # a pair is taken only if cheaper, and the total (not the number of pairs) is minimised
        m, n = ok.shape
        full = np.full((m + n, n + m), INFEASIBLE)
        lost = s.lost_cost * np.minimum(unseen / s.max_lost_s, 1.0)
        full[:m, :n] = np.where(ok, (dist + penalty) / gate + lost[:, None], INFEASIBLE)
        full[np.arange(m), n + np.arange(m)] = (1.0 + s.miss_cost) / 2
        full[m + np.arange(n), np.arange(n)] = (1.0 + s.miss_cost) / 2
        full[m:, n:] = 0.0
        r, c = linear_sum_assignment(full)
        return [(int(a), int(b)) for a, b in zip(r, c, strict=True) if a < m and b < n and ok[a, b]]

    def _output(self, det: Detections, owner: dict[int, Track], world_centers: F64 | None,
                world: F64 | None) -> Detections:
        n = len(det)
        ids = np.full(n, NO_TRACK, np.int64)
        states = [MotionState.UNKNOWN.value] * n
        speeds = np.full(n, np.nan)
        disp = np.full(n, np.nan)
        for i, track in owner.items():
            if track.confirmed:
                ids[i] = track.track_id
                states[i] = track.state.value
                speeds[i] = track.speed
                disp[i] = track.displacement
        cols: dict[str, object] = {"track_ids": ids, "states": tuple(states), "speeds": speeds,
                                   "displacements": disp}
        if world_centers is not None and world is not None:
            cols["centers"] = world_centers
            cols["sizes"] = np.asarray(det.sizes, np.float64) @ np.abs(world[:3, :3]).T
            cols["frame_id"] = self.settings.world_frame_id
        return det.replace(**cols)


class _Observations:
    """The columns of one frame the tracker uses, as float arrays."""

    def __init__(self, det: Detections, centers: F64) -> None:
        self.centers = centers
        self.classes = det.class_names
        self.boxes = np.asarray(det.boxes, np.float64)
        self.depths = np.asarray(det.depths, np.float64)
        wh = np.asarray(det.sizes, np.float64)[:, :2]
        with np.errstate(divide="ignore", invalid="ignore"):
            self.log_sizes = np.where(wh > 0, np.log(np.where(wh > 0, wh, 1.0)), np.nan)

    def measurement(self, i: int) -> Measurement:
        """Detection ``i`` as a :class:`Measurement`."""
        return Measurement(self.centers[i].copy(), float(self.depths[i]), self.boxes[i].copy(),
                           self.log_sizes[i].copy(), self.classes[i])


def _untracked(det: Detections) -> Detections:
    n = len(det)
    return det.replace(track_ids=np.full(n, NO_TRACK, np.int64),
                       states=(MotionState.UNKNOWN.value,) * n,
                       speeds=np.full(n, np.nan), displacements=np.full(n, np.nan))
