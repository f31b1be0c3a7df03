"""The example client's encoder, written from docs/protocol.md, is read by the service's decoder.

This is the proof that the document is enough: examples/publish_frames.py imports nothing
from the project, yet ``service.net.wire.decode_frame`` turns what it produces into the Frame it
meant.  No Zenoh session is started here.
"""

from __future__ import annotations

import argparse
import ast
import importlib.util
import json
import sys
from pathlib import Path
from types import ModuleType
from typing import Any

import cv2
import numpy as np
import pytest

from segmentation.frame import ChannelOrder, Frame, Intrinsics, depth_to_metres
from service.net.wire import COLOR_ENCODINGS, DEPTH_ENCODINGS, decode_frame, peek_header

EXAMPLE = Path(__file__).resolve().parents[2] / "examples" / "publish_frames.py"
PROJECT_PACKAGES = {"segmentation", "models", "training", "service"}
ALLOWED_IMPORTS = {"numpy", "zenoh", "cv2"}
JPEG_MEAN_TOLERANCE = 6.0  # mean abs difference; the scene carries sensor-like noise (sigma 6)
W, H = 160, 120


@pytest.fixture(scope="module")
def client() -> ModuleType:
    spec = importlib.util.spec_from_file_location("publish_frames_example", EXAMPLE)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def expected_depth(depth_m: np.ndarray, encoding: str, scale: float) -> np.ndarray:
    """What the document says the service reads: quantised to ``scale`` (except 32FC1), 0 -> NaN."""
    clean = np.where(np.isfinite(depth_m) & (depth_m > 0), depth_m, 0.0)
    if encoding == "32FC1":
        return depth_to_metres(clean.astype(np.float32), 1.0)
    return depth_to_metres(np.rint(clean / scale).astype(np.uint16), scale)


@pytest.mark.parametrize("depth_encoding", DEPTH_ENCODINGS)
@pytest.mark.parametrize("color_encoding", COLOR_ENCODINGS)
def test_service_decodes_the_example_encoder(client: ModuleType, color_encoding: str,
                                             depth_encoding: str) -> None:
    color, depth = client.make_scene(W, H, t=0.5, seed=3)
    depth = depth.copy()
    depth[:4, :4] = np.nan  # holes, both spellings
    depth[-4:, -4:] = 0.0
    fx, fy, cx, cy = client.default_intrinsics(W, H)
    pose = [float(v) for v in np.eye(4).ravel()]
    pose[3] = 0.25
    msg = client.encode_frame_message(
        color, depth, fx=fx, fy=fy, cx=cx, cy=cy, sequence=11, stamp_ns=1_700_000_000_000_000_001,
        color_encoding=color_encoding, depth_encoding=depth_encoding, depth_scale=0.001,
        distortion=[0.01, -0.002, 0.0, 0.0], pose=pose, frame_id="demo_cam_optical")

    frame = decode_frame(msg, source="demo_cam")

    want = Frame(color, expected_depth(depth, depth_encoding, 0.001),
                 Intrinsics(fx, fy, cx, cy, W, H, (0.01, -0.002, 0.0, 0.0)),
                 timestamp_ns=1_700_000_000_000_000_001, sequence=11, source="demo_cam")
    assert frame.intrinsics == want.intrinsics
    assert (frame.sequence, frame.timestamp_ns, frame.source) == (11, 1_700_000_000_000_000_001, "demo_cam")
    if color_encoding == "jpeg":
        diff = np.abs(frame.bgr().astype(np.int16) - color.astype(np.int16))
        assert diff.mean() < JPEG_MEAN_TOLERANCE
    else:
        np.testing.assert_array_equal(frame.bgr(), color)
    assert frame.channel_order is (ChannelOrder.RGB if color_encoding == "rgb8" else ChannelOrder.BGR)
    np.testing.assert_array_equal(frame.depth, want.depth)  # NaN == NaN here
    assert np.isnan(frame.depth[0, 0]) and np.isnan(frame.depth[-1, -1])
    assert frame.pose is not None
    np.testing.assert_array_equal(frame.pose, np.array(pose).reshape(4, 4))
    assert peek_header(msg)["frame_id"] == "demo_cam_optical"


def test_scene_is_a_table_with_boxes_standing_out(client: ModuleType) -> None:
    color, depth = client.make_scene(640, 480, t=0.0)
    assert color.shape == (480, 640, 3) and color.dtype == np.uint8
    assert depth.shape == (480, 640) and depth.dtype == np.float32
    assert np.isfinite(depth).all() and depth.min() > 0.5 and depth.max() < 3.0
    # the table's depth depends on the row only (column 0 is bare table): three boxes stand out
    nearer = (depth[:, :1] - depth) > 0.01
    count, _, stats, _ = cv2.connectedComponentsWithStats(nearer.astype(np.uint8))
    assert count - 1 == len(client.BOXES) == 3
    assert (stats[1:, cv2.CC_STAT_AREA] > 1000).all()
    moved = client.make_scene(640, 480, t=2.0)[1]
    assert not np.array_equal(moved, depth)  # the last box slides


def test_example_imports_nothing_from_the_project() -> None:
    tree = ast.parse(EXAMPLE.read_text(encoding="utf-8"))
    roots: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            roots.update(a.name.split(".")[0] for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module:
            assert node.level == 0
            roots.add(node.module.split(".")[0])
    third_party = roots - set(sys.stdlib_module_names) - {"__future__"}
    assert third_party <= ALLOWED_IMPORTS, third_party
    assert not roots & PROJECT_PACKAGES


def test_cli_defaults_and_source_check(client: ModuleType) -> None:
    args = client.parse_args([])
    assert (args.connect, args.prefix, args.source, args.frames, args.fps) == (
        "tcp/127.0.0.1:7447", "rgbd", "demo_cam", 20, 10.0)
    assert client.parse_args(["--source", "robot1/head_cam"]).source == "robot1/head_cam"
    for bad in ("", "a//b", "/a", "cam/*", "@service", "a/b?"):
        with pytest.raises(argparse.ArgumentTypeError):
            client.check_source(bad)


def test_describe_detections_handles_null_distance(client: ModuleType) -> None:
    payload: dict[str, Any] = {"sequence": 3, "stamp_ns": 0, "detections": [
        {"class_name": "banana", "id": 1, "distance_m": None, "state": "unknown"},
        {"class_name": "lemon", "id": 2, "distance_m": 1.234, "state": "static"}]}
    line = client.describe_detections(json.dumps(payload).encode())
    assert "2 objects" in line and "banana#1 ?" in line and "lemon#2 1.23 m static" in line
