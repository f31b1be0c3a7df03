"""Tracking: ids, static/dynamic, gating, class penalty, seed mode, world frame; and the issue's
"must hold" figures on a few generated sequences run through the real segmentation."""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pytest
from numpy.typing import NDArray

from segmentation.core.errors import ConfigError, ValidationError
from segmentation.synthetic import SceneConfig, generate_sequence
from service.detections import Detections, MotionState
from service.pipeline import Pipeline, PipelineSettings
from service.tracking import (
    Coordinates,
    MotionTracker,
    SeedTracker,
    TrackerMode,
    TrackerSettings,
    load_extrinsic,
    make_tracker_factory,
)
from service.tracking.evaluate import FrameRecord, collect, score

FPS = 15.0
NS = 1_000_000_000
STATIC, DYNAMIC, UNKNOWN = MotionState.STATIC.value, MotionState.DYNAMIC.value, MotionState.UNKNOWN.value


def stamp(k: float) -> int:
    return round(k * NS / FPS)


def dets(centers: Sequence[Sequence[float]] | NDArray[np.float64], k: float = 0, *,
         classes: Sequence[str] | None = None, boxes: NDArray[np.int32] | None = None,
         sizes: Sequence[Sequence[float]] | None = None) -> Detections:
    """Hand-built detections: objects 8 cm wide, boxes side by side unless given."""
    c = np.asarray(centers, np.float64).reshape(-1, 3)
    n = len(c)
    if boxes is None:
        boxes = np.array([[10 + 70 * i, 10, 40, 40] for i in range(n)], np.int32).reshape(n, 4)
    extent = np.full((n, 3), 0.08) if sizes is None else np.asarray(sizes, np.float64).reshape(n, 3)
    return Detections(source="cam", sequence=int(k), stamp_ns=stamp(k), boxes=boxes,
                      class_ids=np.zeros(n, np.int32), class_names=tuple(classes or ("apple",) * n),
                      scores=np.ones(n, np.float32), centers=c, sizes=extent,
                      distances=np.linalg.norm(c, axis=1), depths=c[:, 2].copy(),
                      valid_depth=np.ones(n, np.float32), track_ids=np.zeros(n, np.int64),
                      states=(UNKNOWN,) * n, speeds=np.zeros(n), displacements=np.zeros(n))


def kinect(points: NDArray[np.float64], rng: np.random.Generator, at_1m: float = 0.01) -> NDArray[np.float64]:
    """Kinect-like noise: sigma = at_1m * z² along the viewing ray, a third of it across."""
    z = points[:, 2]
    ray = points / np.linalg.norm(points, axis=1, keepdims=True)
    sigma = at_1m * z * z
    noisy = points + ray * (rng.normal(size=len(z)) * sigma)[:, None] \
        + rng.normal(size=points.shape) * (sigma / 3)[:, None]
    return np.asarray(noisy, np.float64)


TABLE = np.array([[-0.2, 0.1, 0.9], [0.0, 0.1, 1.0], [0.2, 0.1, 1.1]])


# --- ids, lifecycle, gating ------------------------------------------------------------------

def test_confirmation_ids_and_static_state_without_mutating_input() -> None:
    tracker, rng = MotionTracker(), np.random.default_rng(0)
    outs = []
    for k in range(20):
        d = dets(kinect(TABLE, rng, 0.005), k)
        before = (d.centers.copy(), d.track_ids.copy())
        outs.append(tracker(d))
        assert np.array_equal(d.centers, before[0]) and np.array_equal(d.track_ids, before[1])
    hits = TrackerSettings().confirm_hits
    for out in outs[:hits - 1]:  # tentative: no id yet
        assert (out.track_ids == -1).all() and out.states == (UNKNOWN,) * 3
        assert np.isnan(out.speeds).all() and np.isnan(out.displacements).all()
    for out in outs[hits - 1:]:
        assert out.track_ids.tolist() == [1, 2, 3] and out.states == (STATIC,) * 3
        assert (out.displacements < 0.02).all() and (out.speeds < 0.1).all()
        assert out.frame_id == "camera"


def test_missed_frames_and_occlusion_keep_the_id_timeout_does_not() -> None:
    s = TrackerSettings()
    tracker = MotionTracker(s)
    for k in range(5):
        tracker(dets(TABLE, k))
    out = tracker(dets(TABLE, 8))  # three frames missing from the stream
    assert out.track_ids.tolist() == [1, 2, 3]
    for k in range(9, 15):  # object 2 occluded for 0.4 s
        out = tracker(dets(TABLE[[0, 2]], k))
    assert out.track_ids.tolist() == [1, 3]
    out = tracker(dets(TABLE, 15))
    assert out.track_ids.tolist() == [1, 2, 3]
    gone = 15 + int(s.max_lost_s * FPS) + 2
    for k in range(16, gone):  # object 3 leaves for longer than max_lost_s
        out = tracker(dets(TABLE[:2], k))
    assert tracker.n_confirmed == 2
    for k in range(gone, gone + s.confirm_hits):
        out = tracker(dets(TABLE, k))
    assert out.track_ids.tolist() == [1, 2, 4]


def test_gate_scales_with_the_time_between_frames() -> None:
    tracker = MotionTracker()
    for k in range(5):
        tracker(dets([[0.0, 0.0, 1.0]], k))
    out = tracker(dets([[0.15, 0.0, 1.0]], 5))  # 15 cm in 1/15 s: too far, a new tentative track
    assert out.track_ids.tolist() == [-1]
    tracker = MotionTracker()
    for k in range(5):
        tracker(dets([[0.0, 0.0, 1.0]], k))
    out = tracker(dets([[0.15, 0.0, 1.0]], 11))  # the same jump after 0.4 s: within reach
    assert out.track_ids.tolist() == [1]


def test_fast_object_keeps_its_id_across_missed_frames() -> None:
    tracker, rng = MotionTracker(), np.random.default_rng(1)
    ids = set()
    for k in range(60):
        if k % 7 == 3:
            continue  # a missed frame now and then
        p = np.array([[-0.4 + 0.3 * k / FPS, 0.05 * np.sin(k / 5), 1.0], [0.3, 0.1, 1.2]])
        out = tracker(dets(kinect(p, rng, 0.005), k))
        ids |= {(i, int(t)) for i, t in enumerate(out.track_ids) if t >= 0}
        if k > 20:
            assert out.states[0] == DYNAMIC and out.states[1] == STATIC
            assert abs(out.speeds[0] - 0.3) < 0.1
    assert ids == {(0, 1), (1, 2)}


def test_class_penalty_prefers_the_same_class_but_never_forbids() -> None:
    def crossing(penalty: float) -> list[int]:
        tracker = MotionTracker(TrackerSettings(class_penalty_m=penalty))
        for k in range(5):
            tracker(dets([[0.0, 0, 1], [0.08, 0, 1]], k, classes=("apple", "banana")))
        out = tracker(dets([[0.045, 0, 1], [0.035, 0, 1]], 5, classes=("apple", "banana")))
        return [int(i) for i in out.track_ids]

    assert crossing(0.0) == [2, 1]  # nearest wins: the two swap
    assert crossing(0.05) == [1, 2]
    tracker = MotionTracker()
    for k, cls in enumerate(["apple"] * 5 + ["banana", "unknown", "apple"]):
        out = tracker(dets([[0.0, 0, 1]], k, classes=(cls,)))
    assert out.track_ids.tolist() == [1]  # classifier flicker keeps the id


def test_detection_without_depth_is_untracked() -> None:
    tracker = MotionTracker()
    for k in range(5):
        out = tracker(dets([[0.0, 0, 1], [np.nan, np.nan, np.nan]], k))
    assert out.track_ids.tolist() == [1, -1] and out.states == (STATIC, UNKNOWN)
    assert len(tracker(Detections.empty(source="cam", sequence=5, stamp_ns=stamp(5)))) == 0


def test_stamps_that_do_not_advance_use_the_nominal_rate() -> None:
    tracker = MotionTracker()
    for k in range(40):
        d = dets([[0.03 * k / FPS, 0, 1]], k)
        out = tracker(d.replace(stamp_ns=0))
    assert out.track_ids.tolist() == [1] and abs(out.speeds[0] - 0.03) < 0.015


# --- static or dynamic ---------------------------------------------------------------------------

def test_kinect_noise_never_flips_a_still_object() -> None:
    rng = np.random.default_rng(2)
    z = np.linspace(0.6, 2.5, 8)
    points = np.stack([np.linspace(-0.5, 0.5, 8) * z, 0.1 * z, z], axis=1)
    tracker = MotionTracker()
    for k in range(1500):
        out = tracker(dets(kinect(points, rng, 0.01), k))
        assert DYNAMIC not in out.states
    assert out.track_ids.tolist() == list(range(1, 9))


def test_slow_mover_turns_dynamic_then_static_again() -> None:
    s = TrackerSettings()
    tracker, rng = MotionTracker(s), np.random.default_rng(3)
    speed, stop = 0.03, 90  # 3 cm/s for 6 s, then still
    states, disp, speeds = [], [], []
    for k in range(stop + 60):
        x = speed * min(k, stop) / FPS
        out = tracker(dets(kinect(np.array([[x, 0.1, 1.0]]), rng, 0.005), k))
        states.append(out.states[0])
        disp.append(out.displacements[0])
        speeds.append(out.speeds[0])
    assert abs(np.mean(speeds[20:stop]) - speed) < 0.01 and np.max(speeds[20:stop]) < 3 * speed
    assert np.mean(speeds[-15:]) < 0.01
    moved = [speed * min(k, stop) / FPS for k in range(len(states))]
    first_dynamic = states.index(DYNAMIC)
    assert moved[first_dynamic] > s.epsilon_m - 0.01  # not before it moved epsilon
    assert moved[first_dynamic] < s.epsilon_m + 0.02  # and within 2 cm after
    assert all(st == DYNAMIC for st in states[first_dynamic:stop])
    back = states.index(STATIC, stop)
    assert (back - stop) / FPS <= s.still_time_s + 0.5
    assert disp[-1] < 0.01 and all(st == STATIC for st in states[back:])  # settled at the new place


def test_segmentation_changes_are_not_motion() -> None:
    """A still object whose region flickers between whole and its lower part (centroid 7 cm
    apart), sometimes for several frames, stays static with one id."""
    whole = ([0.0, 0.10, 1.0], [100, 100, 60, 140], [0.12, 0.28, 0.05])
    half = ([0.0, 0.17, 1.0], [100, 170, 60, 70], [0.12, 0.14, 0.05])
    rng, tracker = np.random.default_rng(5), MotionTracker()
    pattern = [half if (rng.random() < 0.3 or 60 <= k < 70) else whole for k in range(200)]
    for k, (c, b, size) in enumerate(pattern):
        out = tracker(dets([c], k, boxes=np.array([b], np.int32), sizes=[size]))
        if k >= 3:
            assert out.track_ids.tolist() == [1] and out.states == (STATIC,)


def test_neighbours_merged_for_a_few_frames_keep_their_ids() -> None:
    a = ([-0.03, 0.1, 1.0], [100, 100, 30, 30], [0.06, 0.06, 0.05])
    b = ([0.03, 0.1, 1.0], [131, 100, 30, 30], [0.06, 0.06, 0.05])
    merged = ([0.0, 0.1, 1.0], [100, 100, 61, 30], [0.12, 0.06, 0.05])
    tracker = MotionTracker()
    for k in range(40):
        objs = [merged] if 10 <= k < 14 or 20 <= k < 21 else [a, b]
        out = tracker(dets([o[0] for o in objs], k, boxes=np.array([o[1] for o in objs], np.int32),
                           sizes=[o[2] for o in objs]))
        assert DYNAMIC not in out.states
    assert out.track_ids.tolist() == [1, 2]


# --- world frame -------------------------------------------------------------------------------

def pose(yaw: float, t: Sequence[float]) -> NDArray[np.float64]:
    c, s = np.cos(yaw), np.sin(yaw)
    m = np.eye(4)
    m[:3, :3] = [[c, 0, s], [0, 1, 0], [-s, 0, c]]
    m[:3, 3] = t
    return m


def test_moving_camera_with_poses_leaves_a_static_table_static() -> None:
    rng = np.random.default_rng(4)
    world_pts = np.array([[-0.3, 0.2, 1.0], [0.0, 0.2, 1.2], [0.3, 0.2, 1.1], [0.1, 0.2, 0.8]])
    cam_mode, world_mode = MotionTracker(), MotionTracker(TrackerSettings(coordinates=Coordinates.WORLD))
    cam_dynamic = 0
    for k in range(90):  # the camera slides 40 cm and turns 25 degrees
        p = pose(np.radians(25) * k / 90, [0.4 * k / 90, 0.0, 0.0])
        cam_pts = (world_pts - p[:3, 3]) @ p[:3, :3]
        d = dets(kinect(cam_pts, rng, 0.005), k)
        out = world_mode(d, pose=p)
        assert DYNAMIC not in out.states
        cam_dynamic += cam_mode(d, pose=p).states.count(DYNAMIC)  # camera mode ignores the pose
    assert out.frame_id == "world" and out.track_ids.tolist() == [1, 2, 3, 4]
    np.testing.assert_allclose(out.centers, world_pts, atol=0.03)
    np.testing.assert_allclose(out.distances, d.distances)  # still the distance from the camera
    assert cam_dynamic > 0


@pytest.mark.parametrize("suffix", [".toml", ".json"])
def test_fixed_extrinsic_from_a_file(tmp_path: Path, suffix: str) -> None:
    m = pose(np.radians(90), [1.0, 2.0, 0.5])
    path = tmp_path / f"extrinsic{suffix}"
    rows = m.tolist()
    path.write_text(json.dumps({"camera_to_world": rows}) if suffix == ".json"
                    else "camera_to_world = [\n" + ",\n".join(str(r) for r in rows) + "\n]\n")
    np.testing.assert_allclose(load_extrinsic(path), m)
    s = TrackerSettings(coordinates=Coordinates.WORLD, extrinsic_file=str(path))
    out = make_tracker_factory(s)("cam")(dets(TABLE))
    np.testing.assert_allclose(out.centers, TABLE @ m[:3, :3].T + m[:3, 3])
    inline = TrackerSettings(coordinates="world", extrinsic=tuple(m.ravel()))  # type: ignore[arg-type]
    np.testing.assert_allclose(MotionTracker(inline)(dets(TABLE)).centers, out.centers)


def test_world_mode_without_any_pose_passes_frames_through() -> None:
    out = MotionTracker(TrackerSettings(coordinates=Coordinates.WORLD))(dets(TABLE))
    assert out.track_ids.tolist() == [-1] * 3 and out.frame_id == "camera"


def test_bad_settings_and_files(tmp_path: Path) -> None:
    with pytest.raises(ValidationError, match="epsilon_m"):
        TrackerSettings(epsilon_m=0)
    with pytest.raises(ValidationError, match="mode"):
        TrackerSettings(mode="magic")  # type: ignore[arg-type]
    with pytest.raises(ValidationError, match="extrinsic"):
        TrackerSettings(extrinsic=(2.0,) * 16)  # not a rotation
    with pytest.raises(ValidationError, match="pose"):
        MotionTracker(TrackerSettings(coordinates=Coordinates.WORLD))(dets(TABLE), pose=np.ones((3, 3)))
    bad = tmp_path / "bad.toml"
    bad.write_text("matrix = 1\n")
    with pytest.raises(ConfigError, match="camera_to_world"):
        load_extrinsic(bad)
    with pytest.raises(ConfigError, match="cannot read"):
        make_tracker_factory(TrackerSettings(extrinsic_file=str(tmp_path / "missing.json")))


# --- seed mode -----------------------------------------------------------------------------------

def test_seed_mode_is_the_original_rule() -> None:
    factory = make_tracker_factory(TrackerSettings(mode=TrackerMode.SEED))
    tracker = factory("cam")
    assert isinstance(tracker, SeedTracker)
    first = tracker(dets([[0, 0, 1.0], [0.3, 0, 1.0], [0, 0, 2.0]], 0, classes=("apple", "apple", "can")))
    assert first.states == (STATIC,) * 3 and first.track_ids.tolist() == [1, 2, 3]
    # apple 1 moves 6 cm away from the camera, apple 2 3 cm; the can is not seen this frame
    out = tracker(dets([[0.3, 0, 1.03], [0, 0, 1.06]], 1, classes=("apple", "apple")))
    assert out.track_ids.tolist() == [2, 1] and out.states == (STATIC, DYNAMIC)
    np.testing.assert_allclose(out.displacements, np.abs(out.distances - [np.hypot(0.3, 1), 1]), atol=1e-9)
    out = tracker(dets([[0, 0, 2.1]], 2, classes=("can",)))  # compared with its last recognition
    assert out.track_ids.tolist() == [3] and out.states == (DYNAMIC,)
    assert out.speeds[0] == pytest.approx(0.1 * FPS / 2)


# --- the pipeline and the figures on generated sequences ---------------------------------

def test_factory_plugs_into_the_pipeline() -> None:
    pipe = Pipeline(PipelineSettings(classify=False), tracker_factory=make_tracker_factory())
    for frame, _ in generate_sequence(SceneConfig(n_frames=4, n_objects=(3, 3)), seed=11):
        det = pipe(frame)
    assert (det.track_ids > 0).sum() >= 2 and "track" in det.timings_ms
    assert set(det.states) <= {STATIC, UNKNOWN}


MUST_SEEDS = range(500, 508)


@pytest.fixture(scope="module")
def generated() -> list[list[FrameRecord]]:
    """8 sequences of 40 frames (1-8 objects, 40 % moving, half of them slowly, 5 % missed
    frames, default sensor noise) through the real segmentation; no classifier (fast)."""
    cfg = SceneConfig(n_frames=40, dropout_probability=0.05, moving_fraction=0.4)
    return collect(cfg, MUST_SEEDS)


def test_must_hold_figures_on_generated_sequences(generated: list[list[FrameRecord]]) -> None:
    factory = make_tracker_factory()
    result = score(generated, lambda: factory("synthetic"))
    assert result.confirmed > 0.9 * result.object_frames
    assert result.accuracy >= 0.98
    assert result.static_reported_dynamic == 0
    assert result.id_switches <= max(1, result.confirmed // 1000)
    assert result.moving_required_dynamic > 0  # the sequences do test motion
    world = score(generated, lambda: make_tracker_factory(
        TrackerSettings(coordinates=Coordinates.WORLD))("synthetic"), world=True)
    assert world.static_reported_dynamic == 0 and world.accuracy >= 0.98
