"""Single generated scenes: determinism, geometry, truth and sensor effects."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from segmentation.frame import Frame
from segmentation.synthetic import GroundTruth, SceneConfig, generate_scene
from tests.segmentation.synthetic.conftest import clean_config, plane_depth

Scenes = list[tuple[Frame, GroundTruth]]
FRUITS = {"apple_red_1", "banana", "lemon", "orange"}


def test_same_seed_is_bit_identical_and_seeds_differ() -> None:
    a, ta = generate_scene(seed=7)
    b, tb = generate_scene(seed=7)
    c, _ = generate_scene(seed=8)
    assert np.array_equal(a.color, b.color)
    assert np.array_equal(a.depth, b.depth, equal_nan=True)
    assert np.array_equal(ta.labels, tb.labels)
    assert ta.to_json_dict() == tb.to_json_dict()
    assert not np.array_equal(a.color, c.color)


def test_frame_fields(default_scenes: Scenes) -> None:
    frame, truth = default_scenes[0]
    assert frame.color.dtype == np.uint8 and frame.color.shape == (480, 640, 3)
    assert frame.depth.dtype == np.float32 and np.isnan(frame.depth).any()
    assert frame.intrinsics.fx == pytest.approx(525.0)
    assert frame.source == "synthetic" and frame.sequence == 0
    assert frame.pose is not None
    assert np.array_equal(frame.pose, truth.camera_pose)
    assert truth.labels.shape == (480, 640) and truth.labels.dtype == np.int32
    rot = truth.camera_pose[:3, :3]
    assert np.allclose(rot.T @ rot, np.eye(3))
    assert 0.5 <= truth.camera_pose[2, 3] <= 0.9


def test_counts_classes_and_label_image(default_scenes: Scenes) -> None:
    classes: set[str] = set()
    for _, truth in default_scenes:
        assert 1 <= truth.n <= 8
        assert np.array_equal(np.unique(truth.labels), np.arange(truth.n + 1))
        assert np.array_equal(np.bincount(truth.labels.ravel())[1:], truth.areas)
        assert list(truth.ids) == sorted(truth.ids)
        classes.update(truth.classes)
    assert classes >= FRUITS | {"box", "can"}
    for seed in range(6):
        _, truth = generate_scene(SceneConfig(n_objects=(3, 4)), seed=seed)
        assert 3 <= truth.n <= 4


def test_objects_in_range_and_mostly_visible(default_scenes: Scenes) -> None:
    for _, truth in default_scenes:
        dist = np.linalg.norm(truth.center_xyz, axis=1)
        assert ((dist >= 0.5 - 1e-9) & (dist <= 1.5 + 1e-9)).all()
        assert (truth.visible_fraction > 0.6).all()
        assert (truth.center_world[:, 2] > 0).all()
        back = (np.c_[truth.center_xyz, np.ones(truth.n)] @ truth.camera_pose.T)[:, :3]
        assert np.allclose(back, truth.center_world)


def test_table_depth_matches_plane_geometry(clean_scenes: Scenes) -> None:
    for frame, truth in clean_scenes:
        expected = plane_depth(frame)
        table = (truth.labels == 0) & (expected < 3.5)
        got = frame.depth[table].astype(np.float64)
        assert np.isfinite(got).all()
        assert np.allclose(got, expected[table], rtol=2e-6, atol=1e-6)


def test_objects_stand_on_the_table_in_front_of_it(clean_scenes: Scenes) -> None:
    for frame, truth in clean_scenes:
        expected = plane_depth(frame)
        intr, pose = frame.intrinsics, truth.camera_pose
        vs, us = np.nonzero(truth.labels)
        z = frame.depth[vs, us].astype(np.float64)
        assert (z < expected[vs, us]).all()  # nearer than the table behind every object pixel
        world = intr.deproject(us, vs, z) @ pose[:3, :3].T + pose[:3, 3]
        height = truth.size_m[truth.labels[vs, us] - 1, 2]
        assert (world[:, 2] > -1e-4).all() and (world[:, 2] < height + 1e-3).all()
        for k in range(truth.n):  # the object's top sits above the table: nearest point high
            sel = truth.labels[vs, us] == k + 1
            assert world[sel, 2].max() > 0.5 * truth.size_m[k, 2]


def test_surface_xyz_is_median_depth_at_mean_pixel(clean_scenes: Scenes) -> None:
    for frame, truth in clean_scenes:
        for k in range(truth.n):
            vs, us = np.nonzero(truth.labels == k + 1)
            z = np.median(frame.depth[vs, us].astype(np.float64))
            xyz = frame.intrinsics.deproject(np.array([us.mean()]), np.array([vs.mean()]),
                                             np.array([z]))[0]
            assert np.allclose(xyz, truth.surface_xyz[k], atol=1e-5)
            assert truth.surface_distance[k] == pytest.approx(np.linalg.norm(xyz), abs=1e-5)


def test_surface_distance_matches_noisy_depth(default_scenes: Scenes) -> None:
    errors = []
    for frame, truth in default_scenes:
        for k in range(truth.n):
            d = frame.depth[truth.labels == k + 1]
            d = d[np.isfinite(d)]
            errors.append(abs(float(np.median(d)) - truth.surface_xyz[k, 2]))
    assert np.median(errors) < 0.003
    assert max(errors) < 0.012


def test_holes_at_depth_edges_and_on_dark_objects(default_scenes: Scenes) -> None:
    edge_nan, inner_nan = [], []
    for frame, truth in default_scenes:
        lab = truth.labels
        edge = np.zeros(lab.shape, bool)
        edge[:, 1:] |= lab[:, 1:] != lab[:, :-1]
        edge[1:, :] |= lab[1:, :] != lab[:-1, :]
        kernel = np.ones((3, 3), np.uint8)
        near_edge = cv2.dilate(edge.astype(np.uint8), kernel, iterations=3) > 0
        lit = (lab > 0) & ~np.isin(lab, np.flatnonzero(truth.dark_fraction > 0) + 1)
        edge_nan.append(np.isnan(frame.depth[edge & (lab > 0)]).mean())
        inner_nan.append(np.isnan(frame.depth[lit & ~near_edge]).mean())
    assert np.mean(edge_nan) > 0.3
    assert np.mean(inner_nan) < 0.02
    cfg = SceneConfig(photo_fraction=0.0, dark_fraction=1.0, can_fraction=0.0,
                      pattern_fraction=0.0, n_objects=(2, 3), edge_hole_probability=0.0,
                      random_hole_fraction=0.0)
    frame, truth = generate_scene(cfg, seed=1)
    assert (truth.dark_fraction == 1.0).all()
    fraction = np.isnan(frame.depth[truth.labels > 0]).mean()
    assert 0.3 < fraction < 0.5  # dark_hole_fraction = 0.4


def test_depth_noise_grows_with_distance_and_is_quantised() -> None:
    base: dict[str, object] = {
        "edge_hole_probability": 0.0, "dark_hole_fraction": 0.0, "random_hole_fraction": 0.0,
        "table_edge_probability": 0.0, "back_wall_probability": 0.0, "n_objects": (0, 0)}
    clean, _ = generate_scene(clean_config(**base), seed=3)
    noisy, _ = generate_scene(clean_config(**base, depth_noise_at_1m=0.0015), seed=3)
    quantised, _ = generate_scene(clean_config(**base, depth_quantum_m=0.001), seed=3)
    z = clean.depth.astype(np.float64)
    diff = noisy.depth.astype(np.float64) - z
    sigmas = []
    for lo, hi in ((0.5, 0.8), (1.0, 1.3), (1.8, 2.6)):
        sel = (z >= lo) & (z < hi)
        assert sel.sum() > 2000
        expected = 0.0015 * np.mean(z[sel] ** 2)
        assert np.std(diff[sel]) == pytest.approx(expected, rel=0.1)
        sigmas.append(np.std(diff[sel]))
    assert sigmas[0] < sigmas[1] < sigmas[2]
    q = quantised.depth[np.isfinite(quantised.depth)].astype(np.float64) * 1000.0
    assert np.abs(q - np.round(q)).max() < 1e-3


def test_truth_json_and_high_resolution() -> None:
    frame, truth = generate_scene(SceneConfig(width=1280, height=720, n_objects=(2, 3)), seed=4)
    assert frame.color.shape == (720, 1280, 3)
    assert frame.intrinsics.fx == pytest.approx(1050.0)
    data = json.loads(json.dumps(truth.to_json_dict()))
    assert "labels" not in data and len(data["objects"]) == truth.n
    assert data["objects"][0]["class"] == truth.classes[0]
    assert data["image_size"] == [1280, 720]


def test_truth_validates_shapes(default_scenes: Scenes) -> None:
    from dataclasses import replace

    from segmentation.core.errors import ValidationError

    _, truth = default_scenes[0]
    with pytest.raises(ValidationError, match="^surface_xyz: "):
        replace(truth, surface_xyz=np.zeros((truth.n + 1, 3)))
    with pytest.raises(ValidationError, match="^classes: "):
        replace(truth, classes=())
