"""Sequences: motion truth, static objects, lighting drift, frame timing."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from segmentation.frame import Frame
from segmentation.synthetic import GroundTruth, SceneConfig, generate_scene, generate_sequence

FPS = 15.0
MOTION = SceneConfig(width=320, height=240, n_frames=10, fps=FPS, n_objects=(4, 6),
                     moving_fraction=0.6, image_margin_px=3)
Sequence = list[tuple[Frame, GroundTruth]]


@pytest.fixture(scope="module")
def sequences() -> list[Sequence]:
    return [list(generate_sequence(MOTION, seed=s)) for s in range(5)]


def _rows(truth: GroundTruth) -> dict[int, int]:
    return {int(i): k for k, i in enumerate(truth.ids)}


def test_moving_objects_move_speed_times_dt_and_static_ones_do_not(
        sequences: list[Sequence]) -> None:
    speeds: list[float] = []
    n_static = 0
    for seq in sequences:
        for (_, a), (_, b) in itertools.pairwise(seq):
            rows_b = _rows(b)
            for i, ka in _rows(a).items():
                if i not in rows_b:
                    continue
                kb = rows_b[i]
                step = b.center_world[kb] - a.center_world[ka]
                assert np.allclose(step, a.velocity_world[ka] / FPS, atol=1e-9)
                assert step[2] == 0.0
                if a.moving[ka]:
                    speeds.append(float(np.linalg.norm(a.velocity_world[ka])))
                else:
                    n_static += 1
                    assert np.array_equal(step, np.zeros(3))
                    assert np.array_equal(a.velocity_world[ka], np.zeros(3))
    moving = np.array(speeds)
    assert n_static > 0 and moving.size > 0
    slow = (moving >= 0.02 - 1e-9) & (moving <= 0.05 + 1e-9)
    fast = (moving >= 0.1 - 1e-9) & (moving <= 0.3 + 1e-9)
    stopped = moving == 0.0
    assert (slow | fast | stopped).all()
    assert slow.any() and fast.any()
    assert stopped.mean() < 0.2


def test_objects_stay_in_view_with_stable_ids(sequences: list[Sequence]) -> None:
    for seq in sequences:
        first = seq[0][1]
        for frame, truth in seq:
            assert set(truth.ids) == set(first.ids)  # nobody leaves the view or vanishes
            uv = frame.intrinsics.project(truth.center_xyz)
            assert ((uv >= 0) & (uv < [frame.intrinsics.width, frame.intrinsics.height])).all()
            assert np.array_equal(truth.moving, first.moving)
            for k, i in enumerate(truth.ids):
                assert truth.classes[k] == first.classes[_rows(first)[int(i)]]


def test_frames_are_timed_and_posed(sequences: list[Sequence]) -> None:
    seq = sequences[0]
    stamps = [f.timestamp_ns for f, _ in seq]
    assert stamps[0] == 0
    assert np.allclose(np.diff(stamps), 1e9 / FPS, atol=1)
    assert [f.sequence for f, _ in seq] == list(range(len(seq)))
    assert all(np.array_equal(f.pose, seq[0][0].pose) for f, _ in seq)
    assert [t.frame_index for _, t in seq] == list(range(len(seq)))


def test_first_frame_equals_generate_scene() -> None:
    frame, truth = next(generate_sequence(MOTION, seed=11))
    single, single_truth = generate_scene(MOTION, seed=11)
    assert np.array_equal(frame.color, single.color)
    assert np.array_equal(frame.depth, single.depth, equal_nan=True)
    assert truth.to_json_dict() == single_truth.to_json_dict()


def test_lighting_drifts_between_frames() -> None:
    steady = SceneConfig(n_frames=8, moving_fraction=0.0, lighting_gain_amplitude=0.0,
                         color_temperature_amplitude=0.0, image_noise_sigma=0.0)
    frames = [f.color.astype(np.float64) for f, _ in generate_sequence(steady, seed=2)]
    assert all(np.array_equal(frames[0], f) for f in frames[1:])
    drifting = SceneConfig(n_frames=8, moving_fraction=0.0, lighting_gain_amplitude=0.2,
                           color_temperature_amplitude=0.1, lighting_period_s_range=(1.0, 1.0),
                           image_noise_sigma=0.0)
    means = [f.color.reshape(-1, 3).mean(axis=0) for f, _ in generate_sequence(drifting, seed=2)]
    brightness = [m.mean() for m in means]
    assert max(brightness) / min(brightness) > 1.05
    blue_red = [m[0] / m[2] for m in means]
    assert max(blue_red) / min(blue_red) > 1.02


def test_dropout_flags_are_seeded() -> None:
    cfg = SceneConfig(n_frames=40, n_objects=(1, 1), dropout_probability=0.3, width=64,
                      height=48, image_margin_px=2)
    flags = [t.dropped for _, t in generate_sequence(cfg, seed=5)]
    assert 0 < sum(flags) < 40
    assert flags == [t.dropped for _, t in generate_sequence(cfg, seed=5)]


def test_touching_objects_are_generated() -> None:
    cfg = SceneConfig(n_objects=(5, 8), touching_fraction=1.0)
    touching = [generate_scene(cfg, seed=s)[1].touching for s in range(4)]
    assert sum(int(t.sum()) for t in touching) >= 8
