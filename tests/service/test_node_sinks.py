"""Failures that repeat on every frame — a log that cannot be written, a source sending junk —
are counted in status and logged sparingly; the service keeps answering."""

from __future__ import annotations

import logging
from collections.abc import Mapping
from pathlib import Path

import pytest

from segmentation.frame import Frame
from segmentation.synthetic import SceneConfig, generate_scene
from service.detections import Detections
from service.net.client import open_session, publish_frame, subscribe_detections, wait_for
from service.net.config import ServiceSettings, ZenohSettings
from service.net.node import DetectionService
from service.pipeline import Pipeline, PipelineSettings
from service.sinks import SinkError
from tests.service.conftest import Answered

PREFIX = "sinkfail"


class FullDisk:
    """A sink whose every write fails, as a log on a full disk does."""

    path = Path("/data/run.xlsx")

    def write(self, det: Detections) -> None:
        raise SinkError(f"{self.path}: cannot append (No space left on device)")

    def flush(self) -> None: ...

    def set_totals(self, totals: Mapping[str, int]) -> None: ...

    def close(self, totals: Mapping[str, int] | None = None) -> None: ...


def test_a_failing_log_is_counted_and_the_service_keeps_answering(
        caplog: pytest.LogCaptureFixture) -> None:
    scene = generate_scene(SceneConfig(n_objects=(2, 2)), seed=9)[0]
    got = Answered()
    caplog.set_level(logging.ERROR, logger="rgbd_detect.service")
    with open_session(ZenohSettings(mode="peer", multicast=False)) as session:
        sub = subscribe_detections(session, got, prefix=PREFIX)
        try:
            with DetectionService(ServiceSettings(prefix=PREFIX),
                                  pipeline=Pipeline(PipelineSettings(classify=False)),
                                  session=session, sinks=[FullDisk()]) as svc:  # type: ignore[list-item]
                for k in range(3):
                    publish_frame(session, Frame(scene.color, scene.depth, scene.intrinsics,
                                                 scene.channel_order, k, k, "cam"), prefix=PREFIX)
                    assert got.wait_for(k)
            # after stop: the workers have finished, and the sinks are written after publishing
            status = svc.status()
        finally:
            sub.undeclare()  # type: ignore[no-untyped-call]
    assert got.sequences == [0, 1, 2]
    assert status["sink_errors"] == {"/data/run.xlsx": {
        "errors": 3, "last_error": "SinkError: /data/run.xlsx: cannot append (No space left on device)"}}
    logged = [r for r in caplog.records if "failed" in r.getMessage()]
    assert len(logged) == 1 and "frames are not logged" in logged[0].getMessage()


def test_a_flood_of_bad_frames_is_counted_but_logged_sparingly(
        caplog: pytest.LogCaptureFixture) -> None:
    caplog.set_level(logging.WARNING, logger="rgbd_detect.service")
    with open_session(ZenohSettings(mode="peer", multicast=False)) as session, \
            DetectionService(ServiceSettings(prefix=PREFIX),
                             pipeline=Pipeline(PipelineSettings(classify=False)),
                             session=session) as svc:
        for i in range(150):  # one at a time, or newest-wins drops most of them unread
            session.put(f"{PREFIX}/junk/frame", b"not a frame")
            assert wait_for(lambda i=i: svc.stats.totals()["rejected"] == i + 1, timeout=30,
                            interval=0.001)
    logged = [r.getMessage() for r in caplog.records if "rejected frame" in r.getMessage()]
    assert [m.split(" of ")[0] for m in logged] == ["rejected frame 1", "rejected frame 2",
                                                     "rejected frame 3", "rejected frame 100"]
