"""The public generators: seeded synthetic RGB-D sequences and single scenes with truth.

Randomness: the scene (camera, table, light, objects, motion) comes from one stream of
``seed`` and each frame's sensor noise from its own stream ``(seed, frame)``, all through
``numpy.random.Generator``; the same seed and config give bit-identical frames, and the
first frame of a sequence equals :func:`generate_scene` with the same seed.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator

import numpy as np

from segmentation.core.errors import ValidationError, describe
from segmentation.core.units import NS_PER_S
from segmentation.frame import Frame
from segmentation.synthetic.config import SceneConfig
from segmentation.synthetic.geometry import pixel_rays
from segmentation.synthetic.layout import SceneSpec, sample_scene
from segmentation.synthetic.motion import Trajectories, simulate, touching_pairs
from segmentation.synthetic.photos import Photo, load_photos
from segmentation.synthetic.render import Render, render_background, render_frame, world_rays
from segmentation.synthetic.sensor import sensor_color, sensor_depth
from segmentation.synthetic.truth import GroundTruth

__all__ = ["SOURCE", "generate_scene", "generate_sequence"]

SOURCE = "synthetic"
"""``Frame.source`` of generated frames."""
SCENE_STREAM = 0
"""Spawn key of the scene's random stream; frame k uses (FRAME_STREAM, k)."""
FRAME_STREAM = 1


def _rng(seed: int, *key: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=key))


def _check_seed(seed: object) -> int:
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or int(seed) < 0:
        raise ValidationError("seed", describe(seed), "an integer >= 0")
    return int(seed)


def _truth(scene: SceneSpec, traj: Trajectories, render: Render, k: int,
           cfg: SceneConfig) -> GroundTruth:
    ws = scene.workspace
    pose, intr = ws.pose, ws.intrinsics
    m = len(scene.objects)
    counts = np.bincount(render.slots.ravel(), minlength=m + 1)[1:].astype(np.int64)
    visible = np.flatnonzero(counts > 0)
    n = int(visible.size)
    remap = np.zeros(m + 1, dtype=np.int32)
    remap[visible + 1] = np.arange(1, n + 1, dtype=np.int32)
    labels = remap[render.slots]
    surface = np.zeros((n, 3))
    flat = labels.ravel()
    pix = np.flatnonzero(flat)
    order = pix[np.argsort(flat[pix], kind="stable")]
    groups = np.split(order, np.cumsum(counts[visible])[:-1]) if n else []
    width = labels.shape[1]
    depth = render.depth.ravel()
    for row, grp in enumerate(groups):
        z = float(np.median(depth[grp]))
        u, v = float(np.mean(grp % width)), float(np.mean(grp // width))
        surface[row] = intr.deproject(np.array([u]), np.array([v]), np.array([z]))[0]
    shapes = traj.shapes(scene, k)
    objs = [scene.objects[i] for i in visible]
    center_world = np.array([shapes[i].center for i in visible], dtype=np.float64).reshape(n, 3)
    center_xyz = (center_world - pose[:3, 3]) @ pose[:3, :3]
    velocity = np.zeros((n, 3))
    velocity[:, :2] = traj.velocities[k, visible]
    touching = touching_pairs(shapes)[visible] if m else np.zeros(0, dtype=bool)
    unocc = np.maximum(render.unoccluded[visible], 1)
    dark = np.bincount(render.slots[render.absorbing], minlength=m + 1)[1:].astype(np.float64)
    return GroundTruth(
        ids=np.array([o.id for o in objs], dtype=np.int64),
        classes=tuple(o.label for o in objs),
        labels=labels,
        surface_xyz=surface,
        surface_distance=np.linalg.norm(surface, axis=1),
        center_xyz=center_xyz,
        center_world=center_world,
        moving=np.array([o.moving for o in objs], dtype=bool),
        velocity_world=velocity,
        camera_pose=pose.copy(),
        size_m=np.array([[2.0 * h for h in o.shape.half] for o in objs]).reshape(n, 3),
        areas=counts[visible],
        visible_fraction=counts[visible] / unocc,
        touching=np.asarray(touching, dtype=bool),
        dark_fraction=dark[visible] / np.maximum(counts[visible], 1),
        frame_index=k,
        timestamp_ns=_timestamp(k, cfg.fps),
        dropped=scene.dropped[k] if k < len(scene.dropped) else False,
    )


def _timestamp(k: int, fps: float) -> int:
    return round(k * NS_PER_S / fps)


def _frames(cfg: SceneConfig, seed: int, scene: SceneSpec, photos: tuple[Photo, ...]
            ) -> Iterator[tuple[Frame, GroundTruth]]:
    ws = scene.workspace
    traj = simulate(scene, cfg.n_frames, cfg.fps)
    rays = world_rays(ws.pose, pixel_rays(ws.intrinsics))
    background = render_background(scene, rays)
    for k in range(cfg.n_frames):
        rng = _rng(seed, FRAME_STREAM, k)
        render = render_frame(scene, traj.shapes(scene, k), background, rays, photos, cfg)
        depth = sensor_depth(render.depth, render.absorbing, cfg, rng)
        gain, temperature = scene.light.at(k / cfg.fps)
        color = sensor_color(render.color, gain, temperature, cfg, rng)
        frame = Frame(color, depth, ws.intrinsics, timestamp_ns=_timestamp(k, cfg.fps),
                      sequence=k, source=SOURCE, pose=ws.pose.copy())
        yield frame, _truth(scene, traj, render, k, cfg)


def _setup(config: SceneConfig | None, seed: object
           ) -> tuple[SceneConfig, int, SceneSpec, tuple[Photo, ...]]:
    cfg = SceneConfig() if config is None else config
    if not isinstance(cfg, SceneConfig):
        raise ValidationError("config", describe(cfg), "a SceneConfig or None")
    s = _check_seed(seed)
    photos = load_photos(cfg.photo_split) if cfg.photo_fraction > 0.0 else ()
    return cfg, s, sample_scene(cfg, _rng(s, SCENE_STREAM), photos), photos


def generate_sequence(config: SceneConfig | None = None, *, seed: int
                      ) -> Iterator[tuple[Frame, GroundTruth]]:
    """``config.n_frames`` frames of one scene from a static camera, with their truth.

    Frames are rendered lazily as the iterator advances; arguments are checked at call time.
    """
    cfg, s, scene, photos = _setup(config, seed)
    return _frames(cfg, s, scene, photos)


def generate_scene(config: SceneConfig | None = None, *, seed: int) -> tuple[Frame, GroundTruth]:
    """One frame: the first frame of ``generate_sequence(config, seed=seed)``."""
    cfg = SceneConfig() if config is None else config
    if not isinstance(cfg, SceneConfig):
        raise ValidationError("config", describe(cfg), "a SceneConfig or None")
    return next(generate_sequence(dataclasses.replace(cfg, n_frames=1), seed=seed))
