"""FramePublisher: frames written into shared memory reach a subscriber in another session
(over TCP on 127.0.0.1, multicast off) byte for byte; without a pool they go as bytes."""

from __future__ import annotations

import json
import logging
from collections.abc import Iterator

import pytest
import zenoh

from segmentation.core.errors import ValidationError
from service.net.client import open_session
from service.net.config import ZenohSettings
from service.net.publisher import FramePublisher
from service.net.wire import decode_frame, encode_frame, encode_frame_parts
from tests.service.conftest import Collector, free_port
from tests.service.test_wire import make_frame

PREFIX = "pubtest"


@pytest.fixture
def sessions() -> Iterator[tuple[zenoh.Session, zenoh.Session]]:
    """A listening session (the receiver) and one connected to it (the camera)."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with open_session(ZenohSettings(mode="peer", listen=(endpoint,), multicast=False)) as rx, \
            open_session(ZenohSettings(mode="peer", connect=(endpoint,), multicast=False)) as tx:
        yield rx, tx


def _receive(rx: zenoh.Session, send: object, n: int = 1) -> tuple[list[tuple[str, bytes]],
                                                                  list[bool]]:
    """Samples on ``<prefix>/**/frame`` after ``send()``, and whether each came as shm."""
    got, shm = Collector(), []

    def on_sample(sample: zenoh.Sample) -> None:
        shm.append(sample.payload.as_shm() is not None)
        got(sample)

    sub = rx.declare_subscriber(f"{PREFIX}/**/frame", on_sample)
    try:
        for _ in range(50):  # the connect is asynchronous: resend until the route is there
            send()  # type: ignore[operator]
            if got.wait(n, timeout=0.2):
                break
        return got.wait(n), shm
    finally:
        sub.undeclare()  # type: ignore[no-untyped-call]


def test_parts_join_to_the_message() -> None:
    frame = make_frame()
    for kw in ({}, {"color_encoding": "jpeg", "depth_encoding": "png16"}, {"frame_id": "cam"}):
        assert b"".join(encode_frame_parts(frame, **kw)) == encode_frame(frame, **kw)  # type: ignore[arg-type]


def test_frame_goes_through_shared_memory_byte_for_byte(
        sessions: tuple[zenoh.Session, zenoh.Session]) -> None:
    rx, tx = sessions
    frame = make_frame()
    pub = FramePublisher(tx, prefix=PREFIX)
    samples, shm = _receive(rx, lambda: pub.publish(frame, frame_id="head"))
    key, payload = samples[0]
    assert key == f"{PREFIX}/robot1/head_cam/frame"
    assert payload == encode_frame(frame, frame_id="head")
    assert shm[0], "the receiver got a copy, not the shared-memory buffer"
    assert pub.shm_frames >= 1 and pub.plain_frames == 0
    back = decode_frame(payload, source="robot1/head_cam")
    assert (back.color == frame.color).all()


def test_no_pool_sends_plain_bytes(sessions: tuple[zenoh.Session, zenoh.Session]) -> None:
    rx, tx = sessions
    frame = make_frame()
    pub = FramePublisher(tx, prefix=PREFIX, shm_mb=0)
    samples, _ = _receive(rx, lambda: pub.publish(frame))
    assert samples[0][1] == encode_frame(frame)
    assert pub.plain_frames >= 1 and pub.shm_frames == 0


def test_frame_larger_than_the_pool_goes_as_bytes_and_is_told_once(
        sessions: tuple[zenoh.Session, zenoh.Session], caplog: pytest.LogCaptureFixture) -> None:
    rx, tx = sessions
    frame = make_frame(w=1280, h=960)  # 3.7 MB, the pool is 1 MB
    pub = FramePublisher(tx, prefix=PREFIX, shm_mb=1)
    with caplog.at_level(logging.INFO, logger="rgbd_detect.client"):
        samples, _ = _receive(rx, lambda: pub.publish(frame))
        pub.publish(frame)
    assert samples[0][1] == encode_frame(frame)
    assert pub.shm_frames == 0 and pub.plain_frames >= 2
    told = [r for r in caplog.records if "shared memory" in r.getMessage()]
    assert len(told) == 1 and "1 MB pool" in told[0].getMessage()


@pytest.mark.parametrize("bad", [-1, 5000, 1.5, True, "32"])
def test_bad_pool_size_is_refused(bad: object) -> None:
    with pytest.raises(ValidationError, match=r"shm_mb: got .*; accepted: an integer 0 to 4096"):
        FramePublisher(None, shm_mb=bad)  # type: ignore[arg-type]


def test_receiver_without_shared_memory_gets_the_same_bytes() -> None:
    """As a subscriber on another machine would: zenoh sends the buffer's content."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"

    def config(side: str) -> zenoh.Config:
        c = zenoh.Config()
        c.insert_json5("scouting/multicast/enabled", "false")
        c.insert_json5(f"{side}/endpoints", json.dumps([endpoint]))
        c.insert_json5("transport/shared_memory/enabled", "false")
        return c

    frame = make_frame()
    with zenoh.open(config("listen")) as rx, zenoh.open(config("connect")) as tx:
        pub = FramePublisher(tx, prefix=PREFIX)
        samples, shm = _receive(rx, lambda: pub.publish(frame))
    assert samples[0][1] == encode_frame(frame)
    assert pub.shm_frames >= 1 and not shm[0]


def test_pool_full_of_held_frames_falls_back_and_recovers(
        sessions: tuple[zenoh.Session, zenoh.Session]) -> None:
    """A receiver that keeps every frame fills the pool: the next frames go as bytes, and
    shared memory is used again once it lets them go."""
    rx, tx = sessions
    frame = make_frame(w=448, h=448)  # 1.0 MB a message, the pool is 4 MB
    held: list[zenoh.Sample] = []
    got = Collector()

    def keep(sample: zenoh.Sample) -> None:
        held.append(sample)  # the sample keeps its shared-memory buffer
        got(sample)

    sub = rx.declare_subscriber(f"{PREFIX}/**/frame", keep)
    try:
        pub = FramePublisher(tx, prefix=PREFIX, shm_mb=4)
        for _ in range(50):  # until the route is there
            pub.publish(frame)
            if got.wait(1, timeout=0.2):
                break
        first = len(got.wait(1))
        for n in range(1, 9):
            pub.publish(frame)
            assert len(got.wait(first + n, timeout=5.0)) >= first + n
        assert pub.plain_frames >= 1, "the pool never filled although every frame was held"
        assert all(p == encode_frame(frame) for _, p in got.samples)
        held.clear()  # released: the buffers go back to the pool
        before = pub.shm_frames
        pub.publish(frame)
        assert pub.shm_frames == before + 1
    finally:
        sub.undeclare()  # type: ignore[no-untyped-call]
