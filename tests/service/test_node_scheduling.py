"""How the service's workers share frames: one in-process Zenoh session (no endpoints,
multicast off) carries the frames to the service and its detections back."""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field

import pytest
import zenoh

from segmentation.frame import Frame
from segmentation.synthetic import SceneConfig, generate_scene
from service.detections import Detections
from service.net.client import open_session, publish_frame, subscribe_detections, wait_for
from service.net.config import ServiceSettings, ZenohSettings
from service.net.messages import detections_from_json, error_from_json
from service.net.node import DetectionService
from service.net.wire import encode_frame
from service.pipeline import Pipeline, PipelineSettings, Prepared
from tests.service.conftest import Answered

PREFIX = "sched"


@dataclass
class Recorded:
    """When and on which thread each frame's halves ran (perf_counter seconds)."""

    prepare: dict[int, tuple[int, float, float]] = field(default_factory=dict)
    finish: dict[int, tuple[int, float, float]] = field(default_factory=dict)


class RecordingPipeline(Pipeline):
    """The real pipeline (no model), each half stretched to a set duration and recorded."""

    def __init__(self, *, prepare_s: float, finish_s: float) -> None:
        super().__init__(PipelineSettings(classify=False, track=False))
        self.prepare_s, self.finish_s, self.rec = prepare_s, finish_s, Recorded()

    def prepare(self, frame: Frame) -> Prepared:
        t0 = time.perf_counter()
        out = super().prepare(frame)
        time.sleep(max(0.0, self.prepare_s - (time.perf_counter() - t0)))
        self.rec.prepare[frame.sequence] = (threading.get_ident(), t0, time.perf_counter())
        return out

    def finish(self, prepared: Prepared) -> Detections:
        t0 = time.perf_counter()
        out = super().finish(prepared)
        time.sleep(max(0.0, self.finish_s - (time.perf_counter() - t0)))
        self.rec.finish[prepared.frame.sequence] = (threading.get_ident(), t0, time.perf_counter())
        return out


@pytest.fixture(scope="module")
def session() -> Iterator[zenoh.Session]:
    with open_session(ZenohSettings(mode="peer", multicast=False)) as s:
        yield s


@pytest.fixture(scope="module")
def scene() -> Frame:
    return generate_scene(SceneConfig(n_objects=(2, 2)), seed=3)[0]


def _numbered(f: Frame, k: int) -> Frame:
    return Frame(f.color, f.depth, f.intrinsics, f.channel_order, k, k, "cam")


def _run(session: zenoh.Session, pipeline: RecordingPipeline, frames: list[Frame], *,
         gap_s: float) -> tuple[list[int], DetectionService]:
    answered = Answered()
    got = answered.sequences
    settings = ServiceSettings(prefix=PREFIX, workers=2)
    sub = subscribe_detections(session, answered, prefix=PREFIX, source="cam")
    try:
        with DetectionService(settings, pipeline=pipeline, session=session) as svc:
            for f in frames:
                publish_frame(session, f, prefix=PREFIX)
                if gap_s < 0:  # one at a time: wait for this frame's answer
                    assert answered.wait_for(f.sequence)
                else:
                    time.sleep(gap_s)  # the publish rate under test
            # the last frame is never dropped: nothing newer replaces it
            assert answered.wait_for(frames[-1].sequence)
    finally:
        sub.undeclare()
    return got, svc


def test_an_idle_service_finishes_each_frame_on_the_thread_that_prepared_it(
        session: zenoh.Session, scene: Frame) -> None:
    pipeline = RecordingPipeline(prepare_s=0.0, finish_s=0.0)
    frames = [_numbered(scene, k) for k in range(6)]
    got, _ = _run(session, pipeline, frames, gap_s=-1)
    assert got == list(range(6))
    for k in got:  # no hand-off between the halves: the same thread, caches warm
        assert pipeline.rec.prepare[k][0] == pipeline.rec.finish[k][0]


def test_a_busy_source_overlaps_prepare_with_the_previous_finish_in_order(
        session: zenoh.Session, scene: Frame) -> None:
    # finish takes longer than the frame interval, prepare less: the next frame's prepare
    # must run on the other worker while this one finishes
    got, svc, rec = _run_in_order(session, RecordingPipeline(prepare_s=0.03, finish_s=0.06),
                                  [_numbered(scene, k) for k in range(12)], gap_s=0.035)
    overlapped = [k for k in got if k - 1 in rec.finish and k in rec.prepare
                  and rec.prepare[k][1] < rec.finish[k - 1][2]]
    assert overlapped, "no frame was prepared while its predecessor finished"
    totals = svc.stats.totals()
    assert totals["frames_in"] == 12
    assert totals["frames_out"] + totals["dropped"] == 12


def _run_in_order(session: zenoh.Session, pipeline: RecordingPipeline, frames: list[Frame], *,
                  gap_s: float) -> tuple[list[int], DetectionService, Recorded]:
    """:func:`_run`, checked: answered in frame order, each once, each finish after the
    previous answered one's."""
    got, svc = _run(session, pipeline, frames, gap_s=gap_s)
    rec = pipeline.rec
    assert got == sorted(got) and len(set(got)) == len(got)
    for k in got[1:]:
        prev = max(j for j in got if j < k)
        assert rec.finish[k][1] >= rec.finish[prev][2]
    return got, svc, rec


def test_two_worker_threads_prepare_two_frames_of_one_source_at_once_and_finish_in_order(
        session: zenoh.Session, scene: Frame) -> None:
    # prepare takes two frame intervals: one source's frames must be prepared two at a time
    _, _, rec = _run_in_order(session, RecordingPipeline(prepare_s=0.08, finish_s=0.0),
                              [_numbered(scene, k) for k in range(10)], gap_s=0.04)
    both = [k for k in rec.prepare if k - 1 in rec.prepare
            and rec.prepare[k][1] < rec.prepare[k - 1][2]]
    assert both, "no frame was prepared while its predecessor was still being prepared"


class GatedPipeline(Pipeline):
    """The real pipeline (no model) that holds each frame until the test opens the gate."""

    def __init__(self) -> None:
        super().__init__(PipelineSettings(classify=False, track=False))
        self.entered = threading.Event()
        self.gate = threading.Event()

    def prepare(self, frame: Frame) -> Prepared:
        self.entered.set()
        assert self.gate.wait(timeout=30)
        return super().prepare(frame)


def test_detect_queries_beyond_max_queries_get_a_busy_reply_at_once(
        session: zenoh.Session, scene: Frame) -> None:
    pipeline = GatedPipeline()
    settings = ServiceSettings(prefix=PREFIX, workers=1, max_queries=1)
    payload = encode_frame(_numbered(scene, 1))
    with DetectionService(settings, pipeline=pipeline, session=session) as svc:
        first = session.get(f"{PREFIX}/detect?source=q", payload=payload, timeout=30)
        assert pipeline.entered.wait(timeout=30)  # the worker holds the first query
        waiting = session.get(f"{PREFIX}/detect?source=q", payload=payload, timeout=30)
        assert wait_for(lambda: svc.status()["queries_waiting"] == 1, timeout=30)
        busy = list(session.get(f"{PREFIX}/detect?source=q", payload=payload, timeout=30))
        assert len(busy) == 1 and busy[0].err is not None  # answered while the gate is shut
        err = error_from_json(busy[0].err.payload.to_bytes())
        assert err["kind"] == "busy" and str(err["message"]).startswith(
            "queries: got one more while 1 wait; accepted: at most 1 waiting (service.max_queries)")
        pipeline.gate.set()
        for replies in (first, waiting):
            (reply,) = list(replies)
            assert reply.ok is not None
            assert detections_from_json(reply.ok.payload.to_bytes())[0].source == "q"
        assert (svc.stats.queries, svc.stats.query_errors) == (3, 1)
