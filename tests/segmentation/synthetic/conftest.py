"""Shared generated scenes (module-independent, cached once per test session)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from numpy.typing import NDArray

from segmentation.frame import Frame
from segmentation.synthetic import GroundTruth, SceneConfig, generate_scene

N_SCENES = 16
CLEAN = {"depth_noise_at_1m": 0.0, "depth_quantum_m": 0.0, "edge_hole_probability": 0.0,
         "dark_hole_fraction": 0.0, "random_hole_fraction": 0.0}


def clean_config(**overrides: object) -> SceneConfig:
    """A config whose depth image is the noiseless, hole-free rendered depth."""
    return dataclasses.replace(SceneConfig(), **{**CLEAN, **overrides})  # type: ignore[arg-type]


def plane_depth(frame: Frame) -> NDArray[np.float64]:
    """z-depth of the table plane z = 0 along every pixel's ray (inf where the ray misses)."""
    intr, pose = frame.intrinsics, np.asarray(frame.pose)
    u = (np.arange(intr.width) - intr.cx) / intr.fx
    v = (np.arange(intr.height) - intr.cy) / intr.fy
    dz = pose[2, 0] * u[None, :] + pose[2, 1] * v[:, None] + pose[2, 2]
    with np.errstate(divide="ignore"):
        return np.where(dz < 0, -pose[2, 3] / dz, np.inf)


@pytest.fixture(scope="session")
def default_scenes() -> list[tuple[Frame, GroundTruth]]:
    return [generate_scene(seed=s) for s in range(N_SCENES)]


@pytest.fixture(scope="session")
def clean_scenes() -> list[tuple[Frame, GroundTruth]]:
    cfg = clean_config(table_edge_probability=0.0, back_wall_probability=0.0)
    return [generate_scene(cfg, seed=s) for s in range(6)]
