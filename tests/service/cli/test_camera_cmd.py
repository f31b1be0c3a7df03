"""``rgbd-detect camera realsense`` for real (issue 19, "A real camera"): the D435 bag played
through Intel's SDK (``--playback``, the live camera's code path) into a running ``serve`` on
127.0.0.1 (multicast off) gives detections on ``<prefix>/<source>/detections``; the same file
as a ``predict`` / ``detect`` / ``dataset capture`` source; one line for each failure."""

from __future__ import annotations

import json
import sys
import threading
import uuid
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from service.camera import realsense
from service.cli import main
from service.detections import Detections
from service.net.client import open_session, subscribe_detections
from service.net.config import ZenohSettings
from tests.service.camera.conftest import needs_sdk
from tests.service.camera.test_realsense import BAG, COLOR_STAMP_NS
from tests.service.conftest import free_port, start_service, wait_alive

ANSWER_TIMEOUT_S = 60.0  # the service's first frame loads the classifier
SCENE_M = (0.4, 3.0)  # office wall, whiteboard, backpack on a chair (SOURCES.md: median 1.47 m)


class _Received:
    def __init__(self) -> None:
        self.detections: list[Detections] = []
        self.arrived = threading.Event()

    def __call__(self, det: Detections, _extras: dict[str, Any]) -> None:
        self.detections.append(det)
        self.arrived.set()


@needs_sdk
@pytest.mark.timeout(240)
def test_playback_into_serve_gives_detections_over_zenoh(
        capsys: pytest.CaptureFixture[str]) -> None:
    prefix, instance = f"t{uuid.uuid4().hex[:8]}", "camera-test"
    proc, endpoint = start_service(prefix, instance=instance)
    received = _Received()
    try:
        with open_session(ZenohSettings(mode="peer", connect=(endpoint,),
                                        multicast=False)) as session:
            wait_alive(session, prefix, instance, proc)
            sub = subscribe_detections(session, received, prefix=prefix, source="d435")
            code = main(["camera", "realsense", "--playback", str(BAG), "--connect", endpoint,
                         "--no-multicast", "--prefix", prefix, "--source", "d435"])
            assert received.arrived.wait(ANSWER_TIMEOUT_S)
            sub.undeclare()  # type: ignore[no-untyped-call]
    finally:
        proc.terminate()
        proc.communicate(timeout=60)
    out = capsys.readouterr().out
    assert code == 0
    assert (f"published 1 frames from Intel RealSense D435 728612070259 ({BAG.name}) on "
            f"{prefix}/d435/frame: 640x480 fx 613.2, depth scale 0.001 m, timestamps "
            "hardware_clock") in out
    (det,) = received.detections
    assert (det.source, det.sequence, det.stamp_ns) == ("d435", 162, COLOR_STAMP_NS)
    assert len(det.boxes) > 0
    near = det.distances[np.isfinite(det.distances)]
    assert near.size and SCENE_M[0] < float(np.median(near)) < SCENE_M[1]
    print(f"{len(det.boxes)} detections, median distance {np.median(near):.2f} m, classes "
          f"{sorted(set(det.class_names))}")


def test_without_the_sdk_it_says_what_to_install_in_one_line(
        monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    monkeypatch.setitem(sys.modules, "pyrealsense2", None)
    monkeypatch.setattr(realsense, "has_wheel", lambda: True)  # a platform pip installs it on
    assert main(["camera", "realsense", "--playback", str(BAG)]) == 1
    (line,) = capsys.readouterr().err.splitlines()
    assert line.startswith("rgbd-detect camera: error: the RealSense SDK (pyrealsense2) cannot "
                           "be imported")
    assert "pip install 'rgbd-detect[realsense]'" in line and "apt install libusb-1.0-0" in line


@pytest.mark.parametrize(("argv", "message"), [
    (["--fps", "0"], "fps: got 0; accepted: an integer > 0"),
    (["--frames", "-2"], "frames: got -2; accepted: an integer >= 0"),
    (["--source", "a b"], "source: got"),
])
def test_bad_options_are_one_line(argv: list[str], message: str,
                                  capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["camera", "realsense", "--playback", str(BAG), *argv]) == 1
    (line,) = capsys.readouterr().err.splitlines()
    assert line.startswith(f"rgbd-detect camera: error: {message}")


@needs_sdk
def test_a_dead_endpoint_fails_naming_it(capsys: pytest.CaptureFixture[str]) -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    assert main(["camera", "realsense", "--playback", str(BAG), "--connect", endpoint,
                 "--no-multicast", "--timeout", "0.5"]) == 1
    assert capsys.readouterr().err.splitlines()[-1].startswith(
        f"rgbd-detect camera: error: zenoh: nothing answered at connect {endpoint}")


@needs_sdk
def test_the_file_is_a_predict_detect_and_capture_source(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    spec = f"realsense:{BAG}"
    assert main(["predict", spec, "--out", str(tmp_path / "p")]) == 0
    assert [p.name for p in (tmp_path / "p" / "frames").iterdir()] == ["000162.jpg"]
    rows = (tmp_path / "p" / "detections.jsonl").read_text().splitlines()
    assert rows and all(json.loads(r)["frame"] == 162 for r in rows), rows[:1]
    capsys.readouterr()
    assert main(["detect", spec, "--json"]) == 0
    totals = json.loads(capsys.readouterr().out.splitlines()[-1])
    assert (totals["frames_in"], totals["frames_processed"]) == (1, 1)
    assert main(["dataset", "capture", spec, "--label", "backpack", "--out",
                 str(tmp_path / "data"), "--quiet"]) == 0
    assert "kept 1 crops of 'backpack' from 1 frames" in capsys.readouterr().out
