"""The service's per-source input handling, without a network."""

from __future__ import annotations

import numpy as np

from segmentation.frame import Frame, radial_to_z
from segmentation.synthetic import SceneConfig, generate_scene
from service.net.config import ServiceSettings
from service.net.node import DetectionService
from service.net.wire import encode_frame
from service.pipeline import Pipeline, PipelineSettings


def test_radial_sources_are_converted_to_z_depth() -> None:
    svc = DetectionService(ServiceSettings(radial_sources=("tof",)),
                           pipeline=Pipeline(PipelineSettings(classify=False, track=False)))
    f, _ = generate_scene(SceneConfig(n_objects=(1, 1)), seed=1)
    payload = encode_frame(f, depth_encoding="32FC1")
    tof, _ = svc._decode(payload, "tof")
    plain, _ = svc._decode(payload, "kinect")
    np.testing.assert_allclose(plain.depth, f.depth, equal_nan=True)
    np.testing.assert_allclose(tof.depth, radial_to_z(f.depth, f.intrinsics), rtol=1e-5, equal_nan=True)
    corner = (0, 0)
    assert float(tof.depth[corner]) < float(plain.depth[corner])  # off-axis: z < radial
    assert isinstance(tof, Frame) and tof.source == "tof"
