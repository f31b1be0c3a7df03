"""Properties of the 3D tracker (service.tracking) over random scenes: what its docstrings
promise of ids and states on every frame, and that a still object stays static."""

from __future__ import annotations

from typing import Any

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.typing import NDArray

from bench.tracking_scenes import scene
from service.detections import Detections, MotionState
from service.tracking import MotionTracker, TrackerSettings

FAST = settings(max_examples=40, deadline=None)
FPS = 15.0
NS = 1_000_000_000
UNKNOWN = MotionState.UNKNOWN.value
TRACKED = {MotionState.STATIC.value, MotionState.DYNAMIC.value}


def detections(centers: NDArray[np.float64], stamp_ns: int, classes: tuple[str, ...],
               boxes: NDArray[np.int32]) -> Detections:
    """One frame's detections at ``centers`` (objects 8 cm across), ids not yet filled."""
    n = len(centers)
    with np.errstate(invalid="ignore"):
        return Detections(source="cam", sequence=0, stamp_ns=stamp_ns, boxes=boxes,
                          class_ids=np.zeros(n, np.int32), class_names=classes,
                          scores=np.ones(n, np.float32), centers=centers,
                          sizes=np.full((n, 3), 0.08), distances=np.linalg.norm(centers, axis=1),
                          depths=centers[:, 2].copy(), valid_depth=np.ones(n, np.float32),
                          track_ids=np.zeros(n, np.int64), states=(UNKNOWN,) * n,
                          speeds=np.zeros(n), displacements=np.zeros(n))


@st.composite
def scenes(draw: st.DrawFn) -> list[Detections]:
    """Frames of a few objects that stand, drift or jump, come and go (some detections
    without a centre), with irregular stamps (repeated ones too): bench/tracking_scenes.py's
    scenes, with Hypothesis choosing their size, speed and presence."""
    return scene(np.random.default_rng(draw(st.integers(0, 2**32 - 1))),
                 n_obj=draw(st.integers(1, 5)), n_frames=draw(st.integers(1, 40)),
                 speed=draw(st.sampled_from([0.0, 0.05, 0.5])), presence=draw(st.floats(0.3, 1.0)))


@FAST
@given(frames=scenes())
def test_ids_and_states_keep_their_promises(frames: list[Detections]) -> None:
    s = TrackerSettings()
    tracker = MotionTracker(s)
    last_id, clock = 0, 0.0
    last_seen: dict[int, float] = {}
    dead: set[int] = set()
    for k, det in enumerate(frames):
        if k:  # the tracker's clock: stamps, or nominal_dt_s when they do not advance
            dt = (det.stamp_ns - frames[k - 1].stamp_ns) / NS
            clock += dt if dt > 0 else s.nominal_dt_s
        before = (det.centers.copy(), det.track_ids.copy())
        out = tracker(det)
        np.testing.assert_array_equal(det.centers, before[0])  # the input is left as it was
        np.testing.assert_array_equal(det.track_ids, before[1])
        assert len(out) == len(det) and out.class_names == det.class_names
        ids = out.track_ids
        tracked = ids != -1
        assert (ids[tracked] >= 1).all()
        assert len(set(ids[tracked].tolist())) == int(tracked.sum())  # unique in a frame
        assert not tracked[~np.isfinite(det.centers).all(axis=1)].any()  # no centre, no track
        for i in np.flatnonzero(~tracked):  # untracked: unknown, NaN speed and displacement
            assert out.states[i] == UNKNOWN
            assert np.isnan(out.speeds[i]) and np.isnan(out.displacements[i])
        for i in np.flatnonzero(tracked):
            assert out.states[i] in TRACKED
            assert out.speeds[i] >= 0 and out.displacements[i] >= 0
        # ids are given in order from 1 and never again: new ones follow the last one given
        new = sorted(i for i in ids[tracked].tolist() if i > last_id)
        assert new == list(range(last_id + 1, last_id + 1 + len(new)))
        last_id = max([last_id, *new])
        # a confirmed track unseen for more than max_lost_s dies: its id never comes back
        now_ids = set(ids[tracked].tolist())
        assert not now_ids & dead
        dead |= {i for i, t in last_seen.items() if i not in now_ids and clock - t > s.max_lost_s}
        last_seen.update(dict.fromkeys(now_ids, clock))


@FAST
@given(at=st.tuples(st.floats(-0.5, 0.5), st.floats(-0.3, 0.3), st.floats(0.4, 2.5)),
       seed=st.integers(0, 2**32 - 1))
def test_a_still_object_keeps_one_id_and_stays_static(at: tuple[float, float, float],
                                                      seed: int) -> None:
    """Still, with half the position noise the tracker is set up for (``noise_floor_m``,
    ``noise_at_1m_m``), for three seconds."""
    s = TrackerSettings()
    tracker, rng = MotionTracker(s), np.random.default_rng(seed)
    z = at[2]
    sigma = 0.5 * float(np.hypot(s.noise_floor_m, s.noise_at_1m_m * z * z))
    box = np.array([[100, 80, 40, 40]], np.int32)
    seen: list[Any] = []
    for k in range(45):
        c = np.asarray([at], np.float64) + rng.normal(0, sigma, (1, 3))
        out = tracker(detections(c, round(k * NS / FPS), ("apple",), box))
        seen.append((int(out.track_ids[0]), out.states[0]))
    confirmed = [(i, state) for i, state in seen if i != -1]
    assert len(confirmed) >= 45 - s.confirm_hits  # confirmed after confirm_hits frames
    assert {i for i, _ in confirmed} == {1}
    assert {state for _, state in confirmed} == {MotionState.STATIC.value}
