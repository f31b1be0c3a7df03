"""The bound on sources: the registry alone, then a service on an in-process Zenoh session."""

from __future__ import annotations

import json
import logging
import threading
from collections.abc import Iterator

import pytest
import zenoh

from segmentation.core.errors import ValidationError
from segmentation.frame import Frame
from segmentation.synthetic import SceneConfig, generate_scene
from service.detections import Detections
from service.net.client import ServiceError, detect, open_session, publish_frame, subscribe_detections
from service.net.config import ServiceSettings, ZenohSettings
from service.net.node import DetectionService
from service.net.wire import WireLimits
from service.pipeline import Pipeline, PipelineSettings
from service.sources import MAX_SOURCE_CHARS, Admission, SourceRegistry, check_source
from tests.service.conftest import Clock

PREFIX = "srcs"



def test_registry_admits_up_to_the_limit_then_reuses_the_longest_idle_slot() -> None:
    clock = Clock()
    reg = SourceRegistry(limit=2, idle_s=10.0, clock=clock)
    assert reg.admit("a") == reg.admit("b") == Admission(True)
    clock.t += 6
    assert reg.admit("a") == Admission(True)  # seen again: now b is the longest idle
    assert reg.admit("c") == Admission(False) and "c" not in reg and len(reg) == 2
    assert reg.idle_slot_in() == pytest.approx(4.0)
    clock.t += 4
    assert reg.idle_slot_in() == 0.0
    assert reg.admit("c") == Admission(True, evicted="b")
    assert "b" not in reg and "a" in reg and "c" in reg
    with pytest.raises(ValidationError, match="limit: got 0; accepted: an integer >= 1"):
        SourceRegistry(limit=0, idle_s=1.0)
    with pytest.raises(ValidationError, match=r"idle_s: got nan; accepted: seconds > 0"):
        SourceRegistry(limit=1, idle_s=float("nan"))


def test_may_join_says_whether_a_valid_frame_would_be_admitted_without_changing_anything() -> None:
    clock = Clock()
    reg = SourceRegistry(limit=1, idle_s=10.0, clock=clock)
    assert reg.may_join("a") and len(reg) == 0  # a free slot; nothing taken by asking
    reg.admit("a")
    assert reg.may_join("a") and not reg.may_join("b")
    clock.t += 10
    assert reg.may_join("b") and "a" in reg  # a may be displaced, and still is not


class Inbox:
    """Messages by key, with a wait on a predicate (an event, not a sleep)."""

    def __init__(self) -> None:
        self.cond = threading.Condition()
        self.dets: list[Detections] = []
        self.errors: list[dict[str, object]] = []

    def on_det(self, det: Detections, _extras: object) -> None:
        with self.cond:
            self.dets.append(det)
            self.cond.notify_all()

    def on_error(self, sample: zenoh.Sample) -> None:
        with self.cond:
            self.errors.append(json.loads(sample.payload.to_bytes()))
            self.cond.notify_all()

    def wait(self, what: str, n: int) -> None:
        with self.cond:
            assert self.cond.wait_for(lambda: len(getattr(self, what)) >= n, timeout=30), what


@pytest.fixture
def session() -> Iterator[zenoh.Session]:
    with open_session(ZenohSettings(mode="peer", multicast=False)) as s:
        yield s


def test_a_service_refuses_sources_beyond_its_limit_and_reuses_idle_slots(
        session: zenoh.Session) -> None:
    scene = generate_scene(SceneConfig(n_objects=(2, 2)), seed=5)[0]

    def frame(source: str, k: int) -> Frame:
        return Frame(scene.color, scene.depth, scene.intrinsics, scene.channel_order, k, k, source)

    settings = ServiceSettings(prefix=PREFIX, max_sources=2, source_idle_s=10.0)
    pipeline = Pipeline(PipelineSettings(classify=False))
    inbox = Inbox()
    subs = [subscribe_detections(session, inbox.on_det, prefix=PREFIX),
            session.declare_subscriber(f"{PREFIX}/**/errors", inbox.on_error)]
    clock = Clock()
    try:
        with DetectionService(settings, pipeline=pipeline, session=session) as svc:
            svc.sources = SourceRegistry(limit=2, idle_s=10.0, clock=clock)
            for i, src in enumerate(["a", "b"]):
                publish_frame(session, frame(src, 0), prefix=PREFIX)
                inbox.wait("dets", i + 1)
            assert set(pipeline.tracked_sources) == {"a", "b"}
            publish_frame(session, frame("c", 0), prefix=PREFIX)
            inbox.wait("errors", 1)
            err = inbox.errors[0]
            assert (err["source"], err["kind"], err["field"]) == ("c", "limit", "source")
            assert str(err["message"]).startswith(
                "source: got 'c', beyond the 2 sources this service keeps state for; accepted:")
            with pytest.raises(ServiceError, match="got 'q', beyond the 2 sources"):
                detect(session, frame("q", 0), prefix=PREFIX, timeout=10)
            status = svc.status()["sources"]
            assert status["(over max_sources)"]["rejected"] == 2 and "c" not in status
            clock.t += 11  # a and b silent for longer than source_idle_s
            publish_frame(session, frame("c", 1), prefix=PREFIX)
            inbox.wait("dets", 3)
            assert inbox.dets[-1].source == "c" and "a" not in svc.sources
            assert set(pipeline.tracked_sources) == {"b", "c"}  # a's tracks are forgotten
            status = svc.status()["sources"]
            assert "a" not in status and status["(forgotten sources)"]["frames_out"] == 1
            assert svc.stats.totals()["frames_out"] == 3  # nothing lost from the totals
    finally:
        for sub in subs:
            sub.undeclare()  # type: ignore[no-untyped-call]


def test_an_oversized_frame_is_rejected_before_it_is_copied(session: zenoh.Session) -> None:
    scene = generate_scene(SceneConfig(n_objects=(2, 2)), seed=5)[0]
    settings = ServiceSettings(prefix=PREFIX)
    inbox = Inbox()
    sub = session.declare_subscriber(f"{PREFIX}/big/errors", inbox.on_error)
    try:
        with DetectionService(settings, pipeline=Pipeline(PipelineSettings(classify=False)),
                              session=session, limits=WireLimits(max_bytes=100_000)) as svc:
            sent = publish_frame(session, Frame(scene.color, scene.depth, scene.intrinsics,
                                                source="big"), prefix=PREFIX)
            inbox.wait("errors", 1)
            assert inbox.errors[0]["field"] == "payload" and inbox.errors[0]["message"] == (
                f"payload: got {sent} bytes; accepted: at most max_bytes = 100000 (WireLimits)")
            counts = svc.status()["sources"]["(new sources)"]  # big was not admitted
            assert (counts["frames_in"], counts["rejected"], counts["frames_out"]) == (1, 1, 0)
            assert "big" not in svc.status()["sources"] and "big" not in svc.sources
            with pytest.raises(ServiceError, match=r"detect: payload: got \d+ bytes; accepted: "
                                                   r"at most max_bytes = 100000"):
                detect(session, Frame(scene.color, scene.depth, scene.intrinsics, source="big"),
                       prefix=PREFIX, timeout=10)
    finally:
        sub.undeclare()  # type: ignore[no-untyped-call]


def test_two_instances_under_one_prefix_split_the_sources(
        session: zenoh.Session, caplog: pytest.LogCaptureFixture) -> None:
    scene = generate_scene(SceneConfig(n_objects=(2, 2)), seed=5)[0]
    inbox = Inbox()
    sub = subscribe_detections(session, inbox.on_det, prefix=PREFIX)
    pipe = PipelineSettings(classify=False)
    a = DetectionService(ServiceSettings(prefix=PREFIX, instance="a", sources="robot1/**"),
                         pipeline=Pipeline(pipe), session=session)
    b = DetectionService(ServiceSettings(prefix=PREFIX, instance="b", sources="robot2/**"),
                         pipeline=Pipeline(pipe), session=session)
    caplog.set_level(logging.WARNING, logger="rgbd_detect.service")
    try:
        with a, b:  # b starts second and sees a's token
            for i, src in enumerate(["robot1/head", "robot2/arm"]):
                publish_frame(session, Frame(scene.color, scene.depth, scene.intrinsics,
                                             source=src), prefix=PREFIX)
                inbox.wait("dets", i + 1)
            assert sorted(d.source for d in inbox.dets) == ["robot1/head", "robot2/arm"]
            assert list(a.status()["sources"]) == ["robot1/head"]
            assert list(b.status()["sources"]) == ["robot2/arm"]
    finally:
        sub.undeclare()  # type: ignore[no-untyped-call]
    warned = [r.getMessage() for r in caplog.records if "other service instance" in r.getMessage()]
    assert len(warned) == 1 and "under srcs: a;" in warned[0] and "(robot2/**)" in warned[0]


@pytest.mark.parametrize("name", ["cam", "robot1/head_cam", "a-b_c.d", "x" * MAX_SOURCE_CHARS])
def test_allowed_source_names(name: str) -> None:
    assert check_source(name) == name


@pytest.mark.parametrize(("name", "match"), [
    ("", r"source: got 0 characters"),
    ("x" * (MAX_SOURCE_CHARS + 1), r"got 201 characters"),
    ("**", r"chunk '\*\*'"),
    ("@admin", r"chunk '@admin'"),
    ("robot/@x", r"chunk '@x'"),
    ("a//b", r"chunk ''"),
    ("two words", r"chunk 'two words'"),
    ("tab\there", r"chunk"),
    ("cam?", r"chunk 'cam\?'"),
    ("end/", r"chunk ''"),
])
def test_forbidden_source_names(name: str, match: str) -> None:
    with pytest.raises(ValidationError, match=match + r".*accepted: one or more '/'-separated chunks"):
        check_source(name)


def test_junk_does_not_keep_a_slot_the_least_recently_valid_source_goes_first(
        session: zenoh.Session) -> None:
    scene = generate_scene(SceneConfig(n_objects=(2, 2)), seed=5)[0]

    def frame(source: str, k: int) -> Frame:
        return Frame(scene.color, scene.depth, scene.intrinsics, scene.channel_order, k, k, source)

    inbox = Inbox()
    subs = [subscribe_detections(session, inbox.on_det, prefix=PREFIX),
            session.declare_subscriber(f"{PREFIX}/**/errors", inbox.on_error)]
    clock = Clock()
    try:
        with DetectionService(ServiceSettings(prefix=PREFIX, max_sources=2, source_idle_s=10.0),
                              pipeline=Pipeline(PipelineSettings(classify=False)), session=session) as svc:
            svc.sources = SourceRegistry(limit=2, idle_s=10.0, clock=clock)
            for i, src in enumerate(["a", "b"]):
                publish_frame(session, frame(src, 0), prefix=PREFIX)
                inbox.wait("dets", i + 1)
            clock.t += 6
            session.put(f"{PREFIX}/a/frame", b"junk from a")  # answered, but keeps no slot fresh
            inbox.wait("errors", 1)
            publish_frame(session, frame("b", 1), prefix=PREFIX)
            inbox.wait("dets", 3)
            clock.t += 5  # a: 11 s without a valid frame; b: 5 s
            publish_frame(session, frame("c", 0), prefix=PREFIX)
            inbox.wait("dets", 4)
            assert inbox.dets[-1].source == "c" and "a" not in svc.sources and "b" in svc.sources
    finally:
        for sub in subs:
            sub.undeclare()  # type: ignore[no-untyped-call]
