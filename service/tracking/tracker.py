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

The tracks live in one table (:class:`~service.tracking.tracks.TrackTable`, a row per track),
so each step runs on every track at once.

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
from service.tracking.motion import decide, predict, update
from service.tracking.settings import Coordinates, TrackerSettings, check_pose
from service.tracking.tracks import (
    STATE_NAMES,
    UNKNOWN_CODE,
    Measured,
    TrackTable,
    measurement_variance,
)

__all__ = ["MotionTracker"]

F64 = NDArray[np.float64]
I64 = NDArray[np.int64]
B = NDArray[np.bool_]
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
        self.tracks = TrackTable()
        self._next_id = 1
        self._clock = 0.0
        self._last_stamp: int | None = None
        self._warned = False

    def reset(self) -> None:
        """Forget every track (ids start again from 1)."""
        self.tracks = TrackTable()
        self._next_id = 1
        self._clock = 0.0
        self._last_stamp = None

    @property
    def n_confirmed(self) -> int:
        """Confirmed tracks alive (seen or lost)."""
        return int(self.tracks.confirmed.sum())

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
        obs = _Observations(det, centers, self.tracks.code(det.class_names))
        dets, rows, free = self._match(obs, now)
        dets, rows = self._step(obs, dets, rows, free, now)
        return self._output(det, dets, rows, centers if world is not None else None, world)

    def _match(self, obs: _Observations, now: float) -> tuple[I64, I64, I64]:
        """Matched (detection, track row) pairs, in association order, and the detections left."""
        dets: list[I64] = []
        rows: list[I64] = []
        free = np.flatnonzero(np.isfinite(obs.centers).all(axis=1))
        confirmed = self.tracks.confirmed
        for stage in (np.flatnonzero(confirmed), np.flatnonzero(~confirmed)):
            ti, di = self._associate(stage, obs, free, now)
            dets.append(free[di])
            rows.append(stage[ti])
            if len(di):
                free = np.delete(free, di)
        return (np.concatenate(dets).astype(np.int64), np.concatenate(rows).astype(np.int64),
                free.astype(np.int64))

    def _step(self, obs: _Observations, dets: I64, rows: I64, free: I64, now: float
              ) -> tuple[I64, I64]:
        """Update matched tracks, retire dead ones, start new ones, confirm and decide; the
        (detection, track row) pairs after, the new tentative tracks with theirs."""
        s, t = self.settings, self.tracks
        before = (t.last_box[t.confirmed], t.last_depth[t.confirmed])
        absorbed = self._absorbed(obs, dets, rows)
        m = obs.take(dets)
        consistent = update(t, rows, m, now, s)
        unmatched = np.ones(len(t), bool)
        unmatched[rows] = False
        unmatched &= ~absorbed
        t.misses[unmatched] += 1
        dead = unmatched & np.where(t.confirmed, now - t.t > s.max_lost_s, t.misses > s.tentative_max_misses)
        keep = ~absorbed & ~dead
        rows = (np.cumsum(keep) - 1)[rows]
        t.keep(keep)
        first = len(t)
        t.start(obs.take(free), now, s)
        seen = t.track_id[rows] >= 0
        ok = np.flatnonzero(seen & consistent)
        decide(t, rows[ok], obs.take(dets[ok]), now, s)
        refs = (np.concatenate([before[0], obs.boxes[dets[seen]]]),
                np.concatenate([before[1], obs.depths[dets[seen]]]))
        dets = np.concatenate([dets, free])
        rows = np.concatenate([rows, np.arange(first, len(t))])
        self._confirm(obs, dets, rows, refs, now)
        return dets, rows

    def _confirm(self, obs: _Observations, dets: I64, rows: I64, refs: tuple[F64, F64],
                 now: float) -> None:
        """Count the clean hits of the frame's tentative tracks (``dets``/``rows`` pairs) and
        confirm those with enough; a hit inside one of the boxes ``refs`` (confirmed tracks'
        last and current detections, and those confirmed here) at a similar depth is not clean:
        a likely fragment of a split object."""
        s, t = self.settings, self.tracks
        tentative = np.flatnonzero(t.track_id[rows] < 0)
        if not len(tentative):
            return
        # largest first, so a fragment confirmed in the same frame as its whole is suspected
        boxes = obs.boxes[dets[tentative]]
        order = np.argsort(-(boxes[:, 2] * boxes[:, 3]), kind="stable")
        d = dets[tentative[order]]
        boxes, depths = obs.boxes[d], obs.depths[d]
        inside: B = (np.asarray(self._contained(boxes, depths, *refs).any(axis=1)) if len(refs[1])
                     else np.zeros(len(d), bool))
        among = self._contained(boxes, depths, boxes, depths)
        confirmed: list[int] = []
        for k, row in enumerate(rows[tentative[order]].tolist()):
            fragment = bool(inside[k]) or bool(among[k, confirmed].any())
            t.clean_hits[row] = 0 if fragment else t.clean_hits[row] + 1
            if t.clean_hits[row] >= s.confirm_hits or t.hits[row] >= s.fragment_confirm_hits:
                t.confirm(row, self._next_id, now)
                self._next_id += 1
                confirmed.append(k)

    def _absorbed(self, obs: _Observations, dets: I64, rows: I64) -> B:
        """Confirmed tracks unmatched since this frame whose last box lies, at a similar depth,
        inside both this frame's box and the usual box of an older confirmed track (so a
        neighbour merged into one region for a while is spared): duplicates born of a fragment
        (a mask over the track rows).  Called after association, before the updates."""
        t = self.tracks
        out = np.zeros(len(t), bool)
        matched = np.zeros(len(t), bool)
        matched[rows] = True
        lost = np.flatnonzero(t.confirmed & (t.misses == 0) & ~matched)
        seen = t.track_id[rows] >= 0
        seen_rows, seen_dets = rows[seen], dets[seen]
        if not len(lost) or not len(seen_rows):
            return out
        boxes, depths = t.last_box[lost], t.last_depth[lost]
        n = len(seen_rows)
        both = self._contained(boxes, depths, np.concatenate([obs.boxes[seen_dets], t.usual_box[seen_rows]]),
                               np.concatenate([obs.depths[seen_dets], t.last_depth[seen_rows]]))
        inside = both[:, :n] & both[:, n:]
        older = t.hits[seen_rows][None, :] > t.hits[lost][:, None]
        out[lost[(inside & older).any(axis=1)]] = True
        return out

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

    def _associate(self, stage: I64, obs: _Observations, dets: I64, now: float) -> tuple[I64, I64]:
        """Optimal pairs within the gate: (indices into ``stage``, indices into ``dets``)."""
        if not len(stage) or not len(dets):
            return np.zeros(0, np.int64), np.zeros(0, np.int64)
        s, t = self.settings, self.tracks
        z = obs.centers[dets]
        pred = predict(t, stage, now)
        gap = pred[:, None, :] - z[None, :, :]
        dist = np.sqrt(np.add.reduce(gap * gap, axis=2))  # as np.linalg.norm(gap, axis=2)
        unseen = now - t.t[stage]
        speed = np.minimum(t.speeds(stage), s.max_speed_m_s)
        jump = np.minimum((speed + s.speed_margin_m_s) * unseen, s.max_jump_m)
        slack = np.maximum(s.gate_m, s.noise_sigmas * np.sqrt(measurement_variance(obs.depths[dets], s)))
        gate = jump[:, None] + slack[None, :]
        labels = t.label_code[stage][:, None]
        classes = obs.codes[dets][None, :]
        differ = (labels != UNKNOWN_CODE) & (classes != UNKNOWN_CODE) & (labels != classes)
        size_gap = np.abs(t.log_size[stage][:, None, :] - obs.log_sizes[dets][None])
        size_gap = np.where(np.isnan(size_gap), 0.0, size_gap).sum(axis=2)  # as np.nansum
        penalty = s.class_penalty_m * differ + s.size_penalty_m * size_gap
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
        pair = (r < m) & (c < n)
        r, c = r[pair], c[pair]
        pair = ok[r, c]
        return r[pair].astype(np.int64), c[pair].astype(np.int64)

    def _output(self, det: Detections, dets: I64, rows: I64, world_centers: F64 | None,
                world: F64 | None) -> Detections:
        n = len(det)
        t = self.tracks
        ids = np.full(n, NO_TRACK, np.int64)
        states = [MotionState.UNKNOWN.value] * n
        speeds = np.full(n, np.nan)
        disp = np.full(n, np.nan)
        seen = t.track_id[rows] >= 0
        d, r = dets[seen], rows[seen]
        ids[d] = t.track_id[r]
        for i, code in zip(d.tolist(), t.state[r].tolist(), strict=True):
            states[i] = STATE_NAMES[code]
        speeds[d] = t.speeds(r)
        disp[d] = t.displacements(r)
        cols: dict[str, object] = {"track_ids": ids, "states": tuple(states), "speeds": speeds,
                                   "displacements": disp}
        if world_centers is not None and world is not None:
            cols["centers"] = world_centers
            cols["sizes"] = np.asarray(det.sizes, np.float64) @ np.abs(world[:3, :3]).T
            cols["frame_id"] = self.settings.world_frame_id
        return det.replace(**cols)


class _Observations:
    """The columns of one frame the tracker uses, as float arrays."""

    def __init__(self, det: Detections, centers: F64, codes: I64) -> None:
        self.centers = centers
        self.classes = det.class_names
        self.codes = codes
        """Class code of each detection."""
        self.boxes = np.asarray(det.boxes, np.float64)
        self.depths = np.asarray(det.depths, np.float64)
        wh = np.asarray(det.sizes, np.float64)[:, :2]
        with np.errstate(divide="ignore", invalid="ignore"):
            self.log_sizes = np.where(wh > 0, np.log(np.where(wh > 0, wh, 1.0)), np.nan)

    def take(self, idx: I64) -> Measured:
        """Detections ``idx`` as :class:`Measured` rows (copies)."""
        return Measured(self.centers[idx], self.depths[idx], self.boxes[idx], self.log_sizes[idx],
                        tuple(self.classes[i] for i in idx.tolist()))


def _untracked(det: Detections) -> Detections:
    n = len(det)
    return det.replace(track_ids=np.full(n, NO_TRACK, np.int64),
                       states=(MotionState.UNKNOWN.value,) * n,
                       speeds=np.full(n, np.nan), displacements=np.full(n, np.nan))
