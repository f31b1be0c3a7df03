"""The RealSense source through Intel's SDK (pyrealsense2), for real: the D435 bag in
tests/data/realsense_rosbag played by the SDK (``realsense:FILE.bag``, the live camera's code
path), specs, errors, and the SDK missing (issue 19, "A real camera").

The SDK pairs the bag's one color image (seq 162, t = 360.714 s) with depth seq 170 (268 ms
later); service.ros's reader of the same file picks seq 169 (102 ms earlier), so the two
registered depths are different captures of the same still scene.
"""

from __future__ import annotations

import logging
import sys
from pathlib import Path

import numpy as np
import pytest

from segmentation.core.errors import ValidationError
from segmentation.frame import ChannelOrder, Frame
from service.camera import CameraError, realsense
from service.camera.realsense import (
    CAMERA_FRAMES,
    RealsenseCamera,
    RealsenseOptions,
    intrinsics_of,
    parse_spec,
    sdk,
)
from service.recording_sources import BagRecording, open_recording
from tests.service.camera.conftest import needs_sdk

BAG = Path(__file__).parents[2] / "data" / "realsense_rosbag" / "single_depth_color_640x480.bag"
SPEC = f"realsense:{BAG}"
COLOR_K = (613.2037, 613.4193, 319.9388, 239.1830)  # SOURCES.md: the color CameraInfo
COLOR_STAMP_NS = 360_713_523_000  # the color image's device timestamp (hardware clock)
SAME_DEPTH_M = 0.02  # median |SDK - service.ros| depth: two captures 370 ms apart, one scene


@pytest.fixture(scope="module")
def played() -> tuple[RealsenseCamera, list[Frame]]:
    camera = RealsenseCamera(options=parse_spec(SPEC) or RealsenseOptions())
    return camera, list(camera.frames(source="d435"))


@needs_sdk
def test_the_sdk_plays_the_bag_as_registered_frames(
        played: tuple[RealsenseCamera, list[Frame]]) -> None:
    camera, frames = played
    (frame,) = frames
    k = frame.intrinsics
    assert (k.fx, k.fy, k.cx, k.cy) == pytest.approx(COLOR_K, abs=1e-3)
    assert (k.width, k.height, k.distortion) == (640, 480, ())  # Brown Conrady, all zero
    assert frame.color.shape == (480, 640, 3) and frame.channel_order is ChannelOrder.RGB
    assert frame.depth.shape == (480, 640)  # aligned to color (the depth camera's fx is 390.4)
    assert frame.timestamp_ns == COLOR_STAMP_NS and frame.sequence == 162
    assert frame.source == "d435"
    valid = np.isfinite(frame.depth) & (frame.depth > 0)
    assert valid.mean() > 0.95
    assert 1.3 < float(np.median(frame.depth[valid])) < 1.7  # SOURCES.md: median 1.47 m
    info = camera.info
    assert info.device == "Intel RealSense D435" and info.serial == "728612070259"
    assert info.depth_scale == pytest.approx(0.001)  # from the depth sensor
    assert info.timestamp_domain == "hardware_clock" and info.intrinsics == k
    assert (info.framesets, info.incomplete) == (1, 0)


@needs_sdk
def test_it_agrees_with_our_own_registration_of_the_same_bag(
        played: tuple[RealsenseCamera, list[Frame]]) -> None:
    (sdk_frame,) = played[1]
    (ours,) = open_recording(BAG).frames()
    assert np.array_equal(sdk_frame.bgr(), ours.bgr())
    assert sdk_frame.intrinsics == ours.intrinsics
    both = (sdk_frame.depth > 0) & (ours.depth > 0)
    diff = np.abs(sdk_frame.depth[both] - ours.depth[both])
    print(f"SDK vs service.ros registration: {both.mean():.1%} of pixels in both, median "
          f"|dz| {np.median(diff) * 1000:.1f} mm, p95 {np.percentile(diff, 95) * 1000:.1f} mm")
    assert both.mean() > 0.95 and float(np.median(diff)) < SAME_DEPTH_M


@needs_sdk
def test_a_spec_says_camera_serial_or_sdk_file_and_a_plain_bag_stays_a_ros_bag() -> None:
    camera = open_recording(SPEC)
    assert isinstance(camera, RealsenseCamera)
    assert (camera.name, camera.fps, len(camera)) == (BAG.name, 6.0, 1)
    assert isinstance(open_recording(BAG), BagRecording)  # read by service.ros, not the SDK
    assert parse_spec("realsense") == RealsenseOptions(frames=CAMERA_FRAMES)
    assert parse_spec("realsense:728612070259") == RealsenseOptions(serial="728612070259",
                                                                    frames=CAMERA_FRAMES)
    assert parse_spec("realsense:a.BAG", frames=5) == RealsenseOptions(playback=Path("a.BAG"),
                                                                       frames=5)
    assert parse_spec("synthetic:1") is None and parse_spec("realsensex") is None


@needs_sdk
@pytest.mark.parametrize(("spec", "match"), [
    ("realsense:", r"accepted: realsense, realsense:SERIAL or realsense:FILE\.bag"),
    ("realsense:12 34", r"serial: got '12 34'; accepted: the camera's serial number"),
    ("realsense:dir/notes.txt", r"playback: got dir/notes\.txt; accepted: a \.bag file"),
    ("realsense:/nowhere/x.bag", r"playback: /nowhere/x\.bag not found"),
])
def test_bad_specs_name_what_is_accepted(spec: str, match: str) -> None:
    with pytest.raises(CameraError, match=match):
        open_recording(spec)


@needs_sdk
def test_a_ros_bag_the_sdk_did_not_record_is_refused_with_the_way_to_read_it(
        tmp_path: Path) -> None:
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS1_NOETIC)
    text = store.types["std_msgs/msg/String"]
    with Writer(tmp_path / "chatter.bag") as w:
        conn = w.add_connection("/chatter", text.__msgtype__, typestore=store)
        w.write(conn, 1, store.serialize_ros1(text(data="hi"), text.__msgtype__))
    with pytest.raises(CameraError, match=r"the RealSense SDK cannot read it .*/file_version.*"
                       r"not another ROS bag \(give that as FILE\.bag, without realsense:\)"):
        open_recording(f"realsense:{tmp_path / 'chatter.bag'}")


def test_options_are_checked() -> None:
    with pytest.raises(CameraError, match=r"fps: got 0; accepted: an integer > 0"):
        RealsenseOptions(fps=0)
    with pytest.raises(CameraError, match=r"frames: got -1; accepted: an integer >= 0"):
        RealsenseOptions(frames=-1)
    with pytest.raises(CameraError, match=r"accepted: one of them"):
        RealsenseOptions(serial="1", playback=BAG)
    with pytest.raises(ValidationError, match=r"source: got .*'two words'.*; accepted"):
        RealsenseOptions(source="two words")


@needs_sdk
def test_no_camera_connected_is_said_and_how_to_play_a_file_instead() -> None:
    if len(sdk().context().query_devices()):
        pytest.skip("a RealSense camera is connected here")
    with pytest.raises(CameraError, match=r"no RealSense camera connected .*realsense:FILE\.bag"):
        open_recording("realsense")


@needs_sdk
def test_distortion_is_kept_only_where_it_is_opencvs(caplog: pytest.LogCaptureFixture) -> None:
    rs = sdk()
    intr = rs.intrinsics()
    intr.width, intr.height, intr.fx, intr.fy, intr.ppx, intr.ppy = 640, 480, 600, 600, 320, 240
    intr.model, intr.coeffs = rs.distortion.brown_conrady, [0.1, -0.2, 0.001, 0.002, 0.05]
    assert intrinsics_of(intr).distortion == pytest.approx((0.1, -0.2, 0.001, 0.002, 0.05))
    intr.model = rs.distortion.inverse_brown_conrady
    with caplog.at_level(logging.WARNING, logger="rgbd_detect.camera"):
        assert intrinsics_of(intr).distortion == ()
    assert "inverse_brown_conrady is not OpenCV's" in caplog.text
    intr.coeffs = [0.0] * 5
    assert intrinsics_of(intr).distortion == ()


@pytest.mark.parametrize(("wheel", "fix"), [
    (True, r"it is not installed; install: pip install 'rgbd-detect\[realsense\]' and the "
           r"libusb-1\.0-0 package \(Debian/Ubuntu: apt install libusb-1\.0-0\)"),
    (False, r"Intel publishes no wheel for .*; install: build librealsense with its Python "
            r"bindings"),
])
def test_without_the_sdk_it_says_what_to_install(monkeypatch: pytest.MonkeyPatch, wheel: bool,
                                                 fix: str) -> None:
    monkeypatch.setitem(sys.modules, "pyrealsense2", None)  # `import pyrealsense2` fails
    monkeypatch.setattr(realsense, "has_wheel", lambda: wheel)
    with pytest.raises(CameraError, match=r"the RealSense SDK \(pyrealsense2\) cannot be "
                       r"imported: " + fix):
        open_recording(SPEC)
