"""ROS 2 over Zenoh: a pure-Python ROS 2 camera node and listener against the Ros2Bridge.

The camera and the listener are written from the published wire formats, not from the
service's helpers: messages are built with the rosbags type store, keys are literal strings
(the type hashes are the ones ROS's own generator embeds in sensor_msgs and vision_msgs), and
the rmw_zenoh attachment is made with zenoh's own serializer.  Real zenoh sessions on
127.0.0.1, multicast scouting off; every wait is on an event.
"""

from __future__ import annotations

import json
import threading
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pytest
import zenoh
from zenoh.ext import Int64, z_deserialize, z_serialize

from models.metadata import UNKNOWN
from segmentation.frame import ChannelOrder, Frame, depth_to_metres
from segmentation.synthetic import SceneConfig, generate_scene
from service.net.ros2_bridge import Ros2Bridge
from service.pipeline import Pipeline
from service.ros2 import KeyStyle, Ros2Settings, cdr
from tests.service.conftest import free_port
from tests.service.ros2.published import (
    BRIDGE_KEYS,
    DET3D_HASH,
    NS,
    RMW_KEYS,
    ROS,
)

SCENE = SceneConfig(n_objects=(3, 4))
SEEDS = (3, 11)
WAIT_S = 20.0
DISTANCE_TOL_M = 0.05


def _session(*, listen: str = "", connect: str = "") -> zenoh.Session:
    conf = zenoh.Config()
    conf.insert_json5("scouting/multicast/enabled", "false")
    if listen:
        conf.insert_json5("listen/endpoints", json.dumps([listen]))
    if connect:
        conf.insert_json5("connect/endpoints", json.dumps([connect]))
    return zenoh.open(conf)


@dataclass
class Listener:
    """A ROS 2 subscriber: samples by arrival, with an event per arrival."""

    samples: list[tuple[str, bytes, bytes | None]] = field(default_factory=list)
    cond: threading.Condition = field(default_factory=threading.Condition)

    def __call__(self, sample: zenoh.Sample) -> None:
        att = sample.attachment.to_bytes() if sample.attachment is not None else None
        with self.cond:
            self.samples.append((str(sample.key_expr), sample.payload.to_bytes(), att))
            self.cond.notify_all()

    def wait(self, n: int) -> list[tuple[str, bytes, bytes | None]]:
        with self.cond:
            assert self.cond.wait_for(lambda: len(self.samples) >= n, timeout=WAIT_S), self.samples
            return list(self.samples)


class Camera:
    """A ROS 2 camera driver: color, registered depth and camera info on ``keys``."""

    def __init__(self, session: zenoh.Session, keys: dict[str, str], *, rmw: bool,
                 color_encoding: str, depth_encoding: str) -> None:
        self.rmw = rmw
        self.color_encoding, self.depth_encoding = color_encoding, depth_encoding
        # three messages within a millisecond: the default congestion control (drop) may lose
        # one on a loaded machine (docs/protocol.md section 10); a test camera must deliver each
        self.pubs = {k: session.declare_publisher(keys[k], congestion_control=zenoh.CongestionControl.BLOCK)
                     for k in ("color", "depth", "info")}
        self.gids = {k: bytes([i + 1] * 16) for i, k in enumerate(self.pubs)}
        self.seq = dict.fromkeys(self.pubs, 0)

    def wait_matched(self) -> None:
        """Wait until the service subscribes every topic (a matching-status event each)."""
        for pub in self.pubs.values():
            ev = threading.Event()

            def on_status(st: zenoh.MatchingStatus, ev: threading.Event = ev) -> None:
                if st.matching:
                    ev.set()

            li = pub.declare_matching_listener(on_status)
            try:
                status: Any = pub.matching_status  # a MatchingStatus object (truthy), not a bool
                assert status.matching or ev.wait(WAIT_S)
            finally:
                li.undeclare()  # type: ignore[no-untyped-call]  # zenoh's stub is untyped

    def _put(self, name: str, msg: Any, msgtype: str) -> None:
        payload = bytes(ROS.serialize_cdr(msg, msgtype, little_endian=True))
        self.seq[name] += 1
        att = z_serialize((Int64(self.seq[name]), Int64(12345), self.gids[name])) if self.rmw else None
        self.pubs[name].put(payload, attachment=att)

    def publish(self, frame: Frame, *, stamp_ns: int, depth_offset_ns: int = 0) -> Frame:
        """Publish ``frame``; returns the frame as the service will see it (quantised depth)."""
        t = ROS.types

        def header(ns: int) -> Any:
            return t["std_msgs/msg/Header"](stamp=t["builtin_interfaces/msg/Time"](
                sec=ns // NS, nanosec=ns % NS), frame_id="camera_color_optical_frame")

        color = frame.color if self.color_encoding == "bgr8" else \
            np.ascontiguousarray(frame.color[:, :, ::-1])
        h, w = color.shape[:2]
        if self.depth_encoding == "16UC1":
            raw = np.nan_to_num(frame.depth * 1000.0, nan=0.0).round().astype(np.uint16)
            seen = depth_to_metres(raw, "mm")
        else:
            raw = frame.depth.astype(np.float32)
            seen = frame.depth
        k = frame.intrinsics.matrix
        self._put("info", t["sensor_msgs/msg/CameraInfo"](
            header=header(stamp_ns), height=h, width=w, distortion_model="plumb_bob",
            d=np.zeros(5), k=k.ravel(), r=np.eye(3).ravel(), p=np.hstack([k, np.zeros((3, 1))]).ravel(),
            binning_x=0, binning_y=0, roi=t["sensor_msgs/msg/RegionOfInterest"](
                x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)), cdr.CAMERA_INFO)
        self._put("depth", t["sensor_msgs/msg/Image"](
            header=header(stamp_ns + depth_offset_ns), height=h, width=w, encoding=self.depth_encoding,
            is_bigendian=0, step=w * raw.itemsize, data=np.frombuffer(raw.tobytes(), np.uint8)), cdr.IMAGE)
        self._put("color", t["sensor_msgs/msg/Image"](
            header=header(stamp_ns), height=h, width=w, encoding=self.color_encoding, is_bigendian=0,
            step=w * 3, data=np.frombuffer(color.tobytes(), np.uint8)), cdr.IMAGE)
        return Frame(frame.color, seen, frame.intrinsics, ChannelOrder.BGR, stamp_ns, 0, "ref")

    def close(self) -> None:
        for pub in self.pubs.values():
            pub.undeclare()  # type: ignore[no-untyped-call]


@pytest.fixture(scope="module")
def pipeline() -> Pipeline:
    return Pipeline()


@pytest.fixture
def sessions() -> Iterator[tuple[zenoh.Session, zenoh.Session]]:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with _session(listen=endpoint) as service, _session(connect=endpoint) as ros:
        yield service, ros


def _run(sessions: tuple[zenoh.Session, zenoh.Session], pipeline: Pipeline, settings: Ros2Settings,
         keys: dict[str, str], *, color_encoding: str, depth_encoding: str) -> dict[str, Any]:
    """Camera -> bridge -> listener for two scenes; checks the messages, returns the run's facts."""
    service, ros = sessions
    got3d, got2d = Listener(), Listener()
    subs = [ros.declare_subscriber(keys["det3d"], got3d), ros.declare_subscriber(keys["det2d"], got2d)]
    sunk: list[tuple[Frame, Any]] = []
    frames: list[Frame] = []

    class Recorder:  # a sink (the service's protocol) that keeps what the bridge logged
        def write(self, det: Any) -> None:
            sunk.append((frames[len(sunk)], det))

    def detector(frame: Frame) -> Any:  # the pipeline, remembering the frames it was given
        frames.append(frame)
        return pipeline(frame)
    camera = Camera(ros, keys, rmw=settings.style is KeyStyle.RMW_ZENOH,
                    color_encoding=color_encoding, depth_encoding=depth_encoding)
    try:
        with Ros2Bridge(settings, session=service, pipeline=detector,
                        sinks=[Recorder()]) as bridge:  # type: ignore[list-item]
            assert bridge.wait_for_subscribers(WAIT_S)
            camera.wait_matched()
            ros.put(keys["color"], b"junk")  # not CDR: counted and skipped, never fatal
            refs = []
            for i, seed in enumerate(SEEDS):
                frame, truth = generate_scene(SCENE, seed=seed)
                stamp = (1_700_000_000 + i) * NS + 250_000_000
                refs.append((camera.publish(frame, stamp_ns=stamp, depth_offset_ns=4_000_000), truth, stamp))
                got3d.wait(i + 1)
                got2d.wait(i + 1)
        status = bridge.status()  # after stop: the worker has finished counting
    finally:
        camera.close()
        for s in subs:
            s.undeclare()  # type: ignore[no-untyped-call]
    assert len(sunk) == len(SEEDS)
    assert pipeline.classifier is not None
    classes = set(pipeline.classifier.metadata.class_names) | {UNKNOWN}
    for i, ((ref_frame, truth, stamp), (frame, det)) in enumerate(zip(refs, sunk, strict=True)):
        # the service decoded what the camera sent
        assert frame.source == settings.source and frame.timestamp_ns == stamp
        assert np.array_equal(frame.bgr(), ref_frame.bgr())
        assert np.array_equal(frame.depth, ref_frame.depth, equal_nan=True)
        assert frame.intrinsics == ref_frame.intrinsics
        # ... found the scene's objects ...
        assert abs(len(det) - len(truth.ids)) <= 1
        assert set(det.class_names) <= classes
        # ... and the listener got exactly those detections
        key3, payload3, att3 = got3d.samples[i]
        key2, payload2, att2 = got2d.samples[i]
        assert (key3, key2) == (keys["det3d"], keys["det2d"])
        msg3 = ROS.deserialize_cdr(payload3, cdr.DETECTION_3D_ARRAY)
        msg2 = ROS.deserialize_cdr(payload2, cdr.DETECTION_2D_ARRAY)
        for msg in (msg3, msg2):
            assert msg.header.frame_id == "camera_color_optical_frame"
            assert msg.header.stamp.sec * NS + msg.header.stamp.nanosec == stamp
            assert len(msg.detections) == len(det)
        for j, d in enumerate(msg3.detections):
            hyp = d.results[0].hypothesis
            assert hyp.class_id == det.class_names[j]
            assert hyp.score == pytest.approx(float(det.scores[j]), abs=1e-6)
            c = d.bbox.center.position
            assert [c.x, c.y, c.z] == pytest.approx(det.centers[j].tolist(), abs=1e-12)
            s = d.bbox.size
            assert [s.x, s.y, s.z] == pytest.approx(det.sizes[j].tolist(), abs=1e-12, nan_ok=True)
            assert d.id == (str(det.track_ids[j]) if det.track_ids[j] >= 0 else "")
            # the object is where the scene put it: its distance matches a true surface distance
            assert np.min(np.abs(truth.surface_distance - np.linalg.norm([c.x, c.y, c.z]))) < DISTANCE_TOL_M
        for j, d in enumerate(msg2.detections):
            x, y, w, h = det.boxes[j].tolist()
            b = d.bbox
            assert (b.center.position.x, b.center.position.y, b.size_x, b.size_y) == \
                pytest.approx((x + w / 2, y + h / 2, w, h))
            assert d.results[0].hypothesis.class_id == det.class_names[j]
        if settings.style is KeyStyle.RMW_ZENOH:
            for att in (att3, att2):
                assert att is not None
                n, ts, gid = z_deserialize(tuple[Int64, Int64, bytes], zenoh.ZBytes(att))
                assert n == i + 1 and ts > 0 and len(gid) == 16
        else:
            assert att3 is None and att2 is None
    return status


def test_rmw_zenoh_camera_to_ros2_listener(sessions: tuple[zenoh.Session, zenoh.Session],
                                           pipeline: Pipeline) -> None:
    settings = Ros2Settings()  # the documented defaults: domain 0, no namespace, Jazzy hashes
    status = _run(sessions, pipeline, settings, RMW_KEYS, color_encoding="bgr8", depth_encoding="16UC1")
    assert status["received"] == {"color": 2, "depth": 2, "info": 2}
    assert status["published"] == 2 and status["rejected"] == 1 and status["lost"] == 0
    assert status["bad_attachments"] == 0


def test_rmw_zenoh_graph_tokens(sessions: tuple[zenoh.Session, zenoh.Session],
                                pipeline: Pipeline) -> None:
    service, ros = sessions
    seen = Listener()  # graph tokens as ROS's graph cache sees them: one event per token
    sub = ros.liveliness().declare_subscriber("@ros2_lv/0/**", seen, history=True)
    try:
        with Ros2Bridge(Ros2Settings(), session=service, pipeline=pipeline):
            tokens = [key for key, _, _ in seen.wait(6)]  # node, 2 publishers, 3 subscriptions
    finally:
        sub.undeclare()  # type: ignore[no-untyped-call]
    zid = str(service.info.zid())
    assert f"@ros2_lv/0/{zid}/0/0/NN/%/%/rgbd_detect" in tokens
    assert (f"@ros2_lv/0/{zid}/0/1/MP/%/%/rgbd_detect/%rgbd_detect%detections_3d/"
            f"vision_msgs::msg::dds_::Detection3DArray_/{DET3D_HASH}/::,:,:,:,,") in tokens
    assert any("/MS/%/%/rgbd_detect/%camera%color%image_raw/sensor_msgs::msg::dds_::Image_/" in t
               for t in tokens)
    assert len(set(tokens)) == 6


def test_bridge_style_camera_to_ros2_listener(sessions: tuple[zenoh.Session, zenoh.Session],
                                              pipeline: Pipeline) -> None:
    settings = Ros2Settings(style=KeyStyle.BRIDGE, namespace="bot1")
    status = _run(sessions, pipeline, settings, BRIDGE_KEYS, color_encoding="rgb8", depth_encoding="32FC1")
    assert status["published"] == 2 and status["rejected"] == 1 and "not a CDR" in status["last_error"]
    assert status["inputs"]["color"] == "bot1/camera/color/image_raw"
