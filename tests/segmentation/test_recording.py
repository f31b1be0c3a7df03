"""Recording and single-frame folders: round trips on real frames and bad input."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from segmentation.core.errors import FormatError, ValidationError
from segmentation.folder_recording import (
    RECORDING_FORMAT,
    RecordingReader,
    depth_to_mm,
    is_recording,
    load_frame_dir,
    write_frame_dir,
    write_recording,
)
from segmentation.frame import ChannelOrder, Frame, Intrinsics
from segmentation.loaders import load_frame

DATA = Path(__file__).resolve().parents[1] / "data"
CH7 = DATA / "slambook_rgbd" / "ch7"
JOIN = DATA / "slambook_rgbd" / "joinMap"
TUM_FR2 = Intrinsics(520.9, 521.0, 325.1, 249.7, 640, 480)
JOINMAP_K = Intrinsics(518.0, 519.0, 325.5, 253.5, 640, 480)
HALF_MM = 0.0005 + 1e-6  # rounding to whole mm, plus float32 slack
TRUTH = {"objects": [{"label": "mug", "box": [300, 200, 60, 80]}], "note": "hand-labelled"}


def _ch7_frames() -> list[Frame]:
    return [load_frame(CH7 / f"{i}.png", CH7 / f"{i}_depth.png", unit="tum", intrinsics=TUM_FR2,
                       timestamp_ns=i * 66_666_667, sequence=10 + i, source="tum-fr2-desk")
            for i in (1, 2)]


def _quat_pose(line: str) -> np.ndarray:
    """tx ty tz qx qy qz qw (slambook pose.txt) to a 4x4 camera-to-world matrix."""
    tx, ty, tz, qx, qy, qz, qw = (float(v) for v in line.split())
    r = np.array([
        [1 - 2 * (qy * qy + qz * qz), 2 * (qx * qy - qz * qw), 2 * (qx * qz + qy * qw)],
        [2 * (qx * qy + qz * qw), 1 - 2 * (qx * qx + qz * qz), 2 * (qy * qz - qx * qw)],
        [2 * (qx * qz - qy * qw), 2 * (qy * qz + qx * qw), 1 - 2 * (qx * qx + qy * qy)]])
    pose = np.eye(4)
    pose[:3, :3], pose[:3, 3] = r, (tx, ty, tz)
    return pose


def _assert_depth_close(got: np.ndarray, want: np.ndarray) -> None:
    assert got.dtype == np.float32
    assert np.array_equal(np.isnan(got), np.isnan(want))
    finite = np.isfinite(want)
    assert np.abs(got[finite] - want[finite]).max() <= HALF_MM


def test_round_trip_real_frames(tmp_path: Path) -> None:
    frames = _ch7_frames()
    rec = tmp_path / "rec"
    n = write_recording(rec, frames, fps=15.0, truth=[TRUTH, None], progress=True)
    assert n == 2
    assert is_recording(rec)
    reader = RecordingReader(rec)
    assert len(reader) == 2
    assert reader.intrinsics == TUM_FR2
    assert reader.fps == 15.0
    assert reader.source == "tum-fr2-desk"
    meta = reader.meta
    assert (meta["format"], meta["version"], meta["depth_unit"]) == (RECORDING_FORMAT, 1, "mm")
    assert meta["frames"][1]["color"] == "color/000001.png"
    assert (rec / "depth" / "000001.png").is_file()
    for want, got in zip(frames, reader, strict=True):
        assert np.array_equal(got.color, want.color)  # PNG is lossless
        _assert_depth_close(got.depth, want.depth)
        assert (got.timestamp_ns, got.sequence, got.source) == \
            (want.timestamp_ns, want.sequence, want.source)
    assert reader.truth(0) == TRUTH
    assert reader.truth(1) is None
    assert reader.frame(-1).timestamp_ns == frames[1].timestamp_ns


def test_depth_file_is_uint16_mm(tmp_path: Path) -> None:
    frame = _ch7_frames()[0]
    write_recording(tmp_path / "rec", [frame], fps=30)
    raw = cv2.imread(str(tmp_path / "rec" / "depth" / "000000.png"), cv2.IMREAD_UNCHANGED)
    tum = cv2.imread(str(CH7 / "1_depth.png"), cv2.IMREAD_UNCHANGED)
    assert raw is not None
    assert tum is not None
    assert raw.dtype == np.uint16
    # TUM stores value/5000 m, so mm = round(value / 5)
    assert np.array_equal(raw, np.rint(tum / 5.0).astype(np.uint16))


def test_nan_and_out_of_range_become_nan(tmp_path: Path) -> None:
    src = _ch7_frames()[0]
    depth = src.depth.copy()
    depth[0, :10] = 70.0  # beyond 65.535 m
    depth[1, :10] = 0.0
    depth[2, :10] = np.nan
    frame = Frame(src.color, depth, src.intrinsics)
    write_recording(tmp_path / "rec", [frame], fps=15)
    got = RecordingReader(tmp_path / "rec").frame(0).depth
    assert np.isnan(got[:3, :10]).all()
    assert np.array_equal(np.isnan(got[3:]), np.isnan(depth[3:]))


def test_depth_to_mm_values() -> None:
    metres = np.array([[1.2344, 1.2346, 65.535, 65.536, np.nan, -1.0, 0.0, 0.0004]])
    assert depth_to_mm(metres).tolist() == [[1234, 1235, 65535, 0, 0, 0, 0, 0]]


def test_pose_and_jpg_round_trip(tmp_path: Path) -> None:
    pose = _quat_pose((JOIN / "pose.txt").read_text().splitlines()[0])
    frame = load_frame(JOIN / "color" / "1.png", JOIN / "depth" / "1.pgm", unit="mm",
                       intrinsics=JOINMAP_K, source="slambook-joinmap", pose=pose)
    write_recording(tmp_path / "rec", [frame], fps=5.0, color_format="jpg")
    assert (tmp_path / "rec" / "color" / "000000.jpg").is_file()
    got = RecordingReader(tmp_path / "rec").frame(0)
    assert got.pose is not None
    assert np.allclose(got.pose, pose)
    assert np.allclose(got.pose[:3, :3] @ got.pose[:3, :3].T, np.eye(3), atol=1e-5)  # a rotation
    diff = np.abs(got.color.astype(int) - frame.color.astype(int))
    assert 0 < diff.mean() < 3  # lossy, but close
    _assert_depth_close(got.depth, frame.depth)  # mm depth survives exactly


def test_rgb_frame_is_stored_as_bgr(tmp_path: Path) -> None:
    bgr = _ch7_frames()[0]
    rgb = Frame(np.ascontiguousarray(bgr.color[:, :, ::-1]), bgr.depth, bgr.intrinsics,
                channel_order=ChannelOrder.RGB)
    write_recording(tmp_path / "rec", [rgb], fps=15)
    got = RecordingReader(tmp_path / "rec").frame(0)
    assert np.array_equal(got.bgr(), bgr.color)


def test_single_frame_dir_round_trip(tmp_path: Path) -> None:
    frame = _ch7_frames()[0]
    write_frame_dir(tmp_path / "f", frame)
    assert sorted(p.name for p in (tmp_path / "f").iterdir()) == \
        ["color.png", "depth.png", "intrinsics.json"]
    got = load_frame_dir(tmp_path / "f", source="desk")
    assert got.intrinsics == TUM_FR2
    assert got.source == "desk"
    assert np.array_equal(got.color, frame.color)
    _assert_depth_close(got.depth, frame.depth)


def test_single_frame_dir_missing_depth(tmp_path: Path) -> None:
    write_frame_dir(tmp_path / "f", _ch7_frames()[0])
    (tmp_path / "f" / "depth.png").unlink()
    with pytest.raises(FormatError, match=r"files \['color.png', 'intrinsics.json'\]"):
        load_frame_dir(tmp_path / "f")
    with pytest.raises(FormatError, match="no such folder"):
        load_frame_dir(tmp_path / "missing")


# ---------------------------------------------------------------- bad recordings


@pytest.fixture
def recording(tmp_path: Path) -> Path:
    rec = tmp_path / "rec"
    write_recording(rec, _ch7_frames(), fps=15.0, truth=[TRUTH, TRUTH])
    return rec


def _edit_meta(rec: Path, **changes: object) -> None:
    meta = json.loads((rec / "meta.json").read_text())
    meta.update(changes)
    (rec / "meta.json").write_text(json.dumps(meta))


def test_corrupt_meta_json(recording: Path) -> None:
    (recording / "meta.json").write_text('{"format": "rgbd-detect-recording", "ver')
    assert not is_recording(recording)
    with pytest.raises(FormatError, match="invalid JSON") as info:
        RecordingReader(recording)
    assert isinstance(info.value.__cause__, json.JSONDecodeError)


def test_wrong_version(recording: Path) -> None:
    _edit_meta(recording, version=2)
    assert is_recording(recording)  # it is one of ours, just newer
    with pytest.raises(FormatError, match=r"version: got 2; accepted: 1"):
        RecordingReader(recording)


def test_wrong_format_marker(recording: Path) -> None:
    _edit_meta(recording, format="something-else")
    assert not is_recording(recording)
    with pytest.raises(FormatError, match="format: got 'something-else'"):
        RecordingReader(recording)


def test_missing_meta(tmp_path: Path) -> None:
    assert not is_recording(tmp_path)
    with pytest.raises(FormatError, match="no such file"):
        RecordingReader(tmp_path)


@pytest.mark.parametrize(("changes", "match"), [
    ({"depth_unit": "cm"}, "depth_unit: got 'cm'"),
    ({"fps": -1}, "fps: got -1"),
    ({"intrinsics": {"fx": 1.0}}, "intrinsics"),
    ({"frames": {"0": {}}}, "frames: got"),
])
def test_bad_meta_fields(recording: Path, changes: dict[str, object], match: str) -> None:
    _edit_meta(recording, **changes)
    with pytest.raises(FormatError, match=match):
        RecordingReader(recording)


def test_path_escaping_recording_rejected(recording: Path) -> None:
    meta = json.loads((recording / "meta.json").read_text())
    meta["frames"][0]["color"] = "../../etc/passwd"
    (recording / "meta.json").write_text(json.dumps(meta))
    with pytest.raises(FormatError, match=r"frames\[0\].color.*relative path inside"):
        RecordingReader(recording)


def test_missing_frame_file(recording: Path) -> None:
    (recording / "color" / "000001.png").unlink()
    reader = RecordingReader(recording)  # meta is fine; images are read lazily
    assert reader.frame(0).shape == (480, 640)
    with pytest.raises(FormatError, match=r"000001\.png: got no such file"):
        reader.frame(1)


def test_index_out_of_range(recording: Path) -> None:
    with pytest.raises(ValidationError, match="index: got 2"):
        RecordingReader(recording).frame(2)


# ---------------------------------------------------------------- bad writes


def test_refuses_non_empty_folder(recording: Path) -> None:
    with pytest.raises(ValidationError, match="not empty"):
        write_recording(recording, _ch7_frames()[:1], fps=15)
    write_recording(recording, _ch7_frames()[:1], fps=15, overwrite=True)
    reader = RecordingReader(recording)
    assert len(reader) == 1
    assert reader.truth(0) is None


def test_no_frames(tmp_path: Path) -> None:
    with pytest.raises(ValidationError, match="at least one Frame"):
        write_recording(tmp_path / "rec", [], fps=15)
    assert not is_recording(tmp_path / "rec")


def test_mixed_cameras(tmp_path: Path) -> None:
    a, b = _ch7_frames()
    other = Frame(b.color, b.depth, JOINMAP_K, source=b.source, timestamp_ns=b.timestamp_ns)
    with pytest.raises(ValidationError, match=r"frames\[1\].intrinsics"):
        write_recording(tmp_path / "rec", [a, other], fps=15)
    assert not is_recording(tmp_path / "rec")  # meta.json is written last


def test_timestamps_must_not_go_back(tmp_path: Path) -> None:
    a, b = _ch7_frames()
    with pytest.raises(ValidationError, match="non-decreasing"):
        write_recording(tmp_path / "rec", [b, a], fps=15)


@pytest.mark.parametrize(("truth", "match"), [
    ([TRUTH], "one entry per frame"),
    ([TRUTH, TRUTH, TRUTH], "more entries than frames"),
    ([TRUTH, ["not", "a", "dict"]], r"truth\[1\]: got \['not'"),
    ([TRUTH, {"score": float("nan")}], r"truth\[1\].*without NaN"),
])
def test_bad_truth(tmp_path: Path, truth: list[object], match: str) -> None:
    with pytest.raises(ValidationError, match=match):
        write_recording(tmp_path / "rec", _ch7_frames(), fps=15, truth=truth)  # type: ignore[arg-type]


@pytest.mark.parametrize(("kwargs", "match"), [
    ({"fps": 0.0}, r"fps: got 0\.0"),
    ({"fps": 15, "color_format": "bmp"}, "color_format: got 'bmp'"),
])
def test_bad_options(tmp_path: Path, kwargs: dict[str, object], match: str) -> None:
    with pytest.raises(ValidationError, match=match):
        write_recording(tmp_path / "rec", _ch7_frames(), **kwargs)  # type: ignore[arg-type]
