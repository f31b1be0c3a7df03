"""ROS bags (ROS 1 with LZ4/BZ2 chunks, ROS 2 MCAP and sqlite3) and TUM folders as frames.

The real recording is Intel's D435 bag in tests/data/realsense_rosbag (depth NOT registered to
color); the ROS 2 and small ROS 1 bags are written here with rosbags' writers.
"""

from __future__ import annotations

import struct
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import cv2
import numpy as np
import pytest
from numpy.typing import NDArray
from rosbags.rosbag1 import Writer as Writer1
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as Writer2
from rosbags.typesys import Stores, get_typestore

from segmentation.core.errors import FormatError, ValidationError
from segmentation.frame import Frame, Intrinsics
from segmentation.measure import measure
from segmentation.registration import DepthModel, edge_alignment
from segmentation.segment import segment
from service.recording_sources import open_recording
from service.ros import Align, BagOptions, BagReader
from service.ros.images import decode, image_kind
from service.ros.sync import pair_by_time

DATA = Path(__file__).parents[1] / "data"
BAG = DATA / "realsense_rosbag" / "single_depth_color_640x480.bag"
DESK = DATA / "slambook_rgbd" / "ch7"
SCENE_DEPTH_M = (0.4, 3.0)  # office wall, whiteboard, backpack on a chair (SOURCES.md: median 1.47 m)
IMAGE, INFO = "sensor_msgs/msg/Image", "sensor_msgs/msg/CameraInfo"
MS = 1_000_000


# ---------------------------------------------------------------- writing test bags
class Msgs:
    """Message objects of the ROS 1 (noetic) or ROS 2 (latest) typestore."""

    def __init__(self, ros2: bool) -> None:
        self.ros2 = ros2
        self.ts = get_typestore(Stores.LATEST if ros2 else Stores.ROS1_NOETIC)

    def t(self, name: str) -> Any:
        return self.ts.types[name]

    def header(self, ns: int, frame: str) -> Any:
        stamp = self.t("builtin_interfaces/msg/Time")(sec=ns // 10**9, nanosec=ns % 10**9)
        h = self.t("std_msgs/msg/Header")
        return h(stamp=stamp, frame_id=frame) if self.ros2 else h(seq=0, stamp=stamp, frame_id=frame)

    def image(self, ns: int, frame: str, arr: NDArray[Any], enc: str, *, big: bool = False,
              pad: int = 0) -> Any:
        a = np.ascontiguousarray(arr.astype(arr.dtype.newbyteorder(">" if big else "<")))
        rows = a.view(np.uint8).reshape(a.shape[0], -1)
        data = np.concatenate([rows, np.zeros((a.shape[0], pad), np.uint8)], axis=1).ravel()
        return self.t(IMAGE)(header=self.header(ns, frame), height=a.shape[0], width=a.shape[1], encoding=enc,
                             is_bigendian=int(big), step=rows.shape[1] + pad, data=data)

    def compressed(self, ns: int, frame: str, fmt: str, data: bytes) -> Any:
        return self.t("sensor_msgs/msg/CompressedImage")(header=self.header(ns, frame), format=fmt,
                                                         data=np.frombuffer(data, np.uint8))

    def info(self, ns: int, frame: str, k: Intrinsics) -> Any:
        d = np.array(k.distortion or (0.0,) * 5)
        fields = {"d": d, "k": k.matrix.ravel(), "r": np.eye(3).ravel(), "p": np.zeros(12)}
        if not self.ros2:
            fields = {key.upper(): v for key, v in fields.items()}
        roi = self.t("sensor_msgs/msg/RegionOfInterest")(x_offset=0, y_offset=0, height=0, width=0,
                                                         do_rectify=False)
        return self.t(INFO)(header=self.header(ns, frame), height=k.height, width=k.width,
                            distortion_model="plumb_bob", binning_x=0, binning_y=0, roi=roi, **fields)

    def tf_static(self, edges: list[tuple[str, str, NDArray[np.float64]]]) -> Any:
        out = []
        for parent, child, m in edges:
            q = _quaternion(m[:3, :3])
            tr = self.t("geometry_msgs/msg/Transform")(
                translation=self.t("geometry_msgs/msg/Vector3")(x=m[0, 3], y=m[1, 3], z=m[2, 3]),
                rotation=self.t("geometry_msgs/msg/Quaternion")(x=q[0], y=q[1], z=q[2], w=q[3]))
            out.append(self.t("geometry_msgs/msg/TransformStamped")(
                header=self.header(0, parent), child_frame_id=child, transform=tr))
        return self.t("tf2_msgs/msg/TFMessage")(transforms=out)


def _quaternion(r: NDArray[np.float64]) -> tuple[float, float, float, float]:
    w = np.sqrt(max(0.0, 1 + r[0, 0] + r[1, 1] + r[2, 2])) / 2
    return ((r[2, 1] - r[1, 2]) / (4 * w), (r[0, 2] - r[2, 0]) / (4 * w), (r[1, 0] - r[0, 1]) / (4 * w), w)


def write_bag(path: Path, m: Msgs, msgs: list[tuple[str, str, int, Any]], *, storage: str = "bz2") -> Path:
    """msgs: (topic, msgtype, log time ns, message).  ROS 1: storage 'bz2'/'lz4'/'none';
    ROS 2: 'mcap'/'sqlite3'."""
    if m.ros2:
        plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
        with Writer2(path, version=9, storage_plugin=plugin) as w2:
            conns2: dict[str, Any] = {}
            for topic, typ, ns, msg in msgs:
                if topic not in conns2:
                    conns2[topic] = w2.add_connection(topic, typ, typestore=m.ts)
                c = conns2[topic]
                w2.write(c, ns, m.ts.serialize_cdr(msg, typ))
        return path
    w1 = Writer1(path)
    if storage != "none":
        fmt = Writer1.CompressionFormat
        w1.set_compression(fmt.BZ2 if storage == "bz2" else fmt.LZ4)
    with w1:
        conns1: dict[str, Any] = {}
        for topic, typ, ns, msg in msgs:
            if topic not in conns1:
                conns1[topic] = w1.add_connection(topic, typ, typestore=m.ts)
            c = conns1[topic]
            w1.write(c, ns, m.ts.serialize_ros1(msg, typ))
    return path


SMALL_K = Intrinsics(30.0, 30.0, 15.5, 11.5, 32, 24)


def small_bag(path: Path, *, ros2: bool = False, color_enc: str = "rgb8", info: bool = True,
              storage: str = "bz2", depth_mm: int = 1000) -> Path:
    """Three color frames at 30 fps; depth (constant, in mm) 4 ms late, plus an extra depth."""
    m = Msgs(ros2)
    msgs: list[tuple[str, str, int, Any]] = []
    if info:
        msgs += [("/cam/color/camera_info", INFO, 1, m.info(1, "cam", SMALL_K)),
                 ("/cam/depth/camera_info", INFO, 1, m.info(1, "cam", SMALL_K))]
    color = np.zeros((24, 32, 3), np.uint8)
    color[..., 0] = 200  # red in rgb order
    for i in range(3):
        t = 10**9 + i * 33 * MS
        img = m.image(t, "cam", color, color_enc)
        msgs += [("/cam/color/image_raw", IMAGE, t, img),
                 ("/cam/depth/image_raw", IMAGE, t + 4 * MS,
                  m.image(t + 4 * MS, "cam", np.full((24, 32), depth_mm, np.uint16), "16UC1"))]
    msgs.append(("/cam/depth/image_raw", IMAGE, 10**9 + 83 * MS,
                 m.image(10**9 + 83 * MS, "cam", np.full((24, 32), depth_mm, np.uint16), "16UC1")))
    return write_bag(path, m, sorted(msgs, key=lambda x: x[2]), storage=storage)


# ---------------------------------------------------------------- the real RealSense bag
@pytest.fixture(scope="module")
def realsense() -> tuple[BagReader, Frame, Frame]:
    reader = BagReader(BAG)
    (registered,) = list(reader.frames())
    (unregistered,) = list(BagReader(BAG, options=BagOptions(align=Align.NONE)).frames())
    return reader, registered, unregistered


def test_realsense_streams(realsense: tuple[BagReader, Frame, Frame]) -> None:
    reader, frame, _ = realsense
    s = reader.streams
    assert s.color_topic == "/device_0/sensor_1/Color_0/image/data"
    assert s.depth_topic == "/device_0/sensor_0/Depth_0/image/data"
    assert s.depth_info_topic == "/device_0/sensor_0/Depth_0/info/camera_info"
    assert s.color_intrinsics.fx == pytest.approx(613.2037, abs=1e-3)
    assert s.depth_intrinsics.fx == pytest.approx(390.4315, abs=1e-3)
    assert s.depth_scale == pytest.approx(0.001)
    assert "RealSense" in s.extrinsic_source
    np.testing.assert_allclose(s.transform[:3, 3], (0.01431, 0.00060, 0.00061), atol=2e-5)
    assert len(reader) == 1 and reader.pairs[0].depth == 0  # seq 169 (102 ms away), not 170 (268 ms)
    assert reader.fps == pytest.approx(6.0, rel=0.01)  # from the two depth stamps
    assert frame.intrinsics == s.color_intrinsics and frame.timestamp_ns == 360_713_523_000


def test_realsense_registered_edges_line_up(realsense: tuple[BagReader, Frame, Frame]) -> None:
    _, reg, unreg = realsense
    good, bad = edge_alignment(reg.depth, reg.bgr()), edge_alignment(unreg.depth, unreg.bgr())
    print(f"edge alignment registered {good}, unregistered {bad}")
    assert good.edge_pixels > 50 and bad.edge_pixels > 50
    assert good.score > 0.5 > 0.1 > bad.score
    assert good.chamfer_px < bad.chamfer_px - 3.0
    shifted = [edge_alignment(np.roll(reg.depth, s, axis=a), reg.bgr()).score
               for a in (0, 1) for s in (-4, 4)]
    assert good.score > max(shifted) + 0.2  # the alignment peaks where the registration put it


def test_realsense_plausible_distances(realsense: tuple[BagReader, Frame, Frame]) -> None:
    _, frame, _ = realsense
    assert np.isfinite(frame.depth).mean() > 0.9 and 1.3 < np.nanmedian(frame.depth) < 1.7
    regions = segment(frame)
    m = measure(frame, regions)
    print("region depths", np.round(m.depth_m, 2))
    assert len(regions) >= 3
    assert np.all(np.isfinite(m.depth_m))
    lo, hi = SCENE_DEPTH_M
    assert np.all((m.depth_m > lo) & (m.depth_m < hi)) and np.all(m.distance_m < hi)


def test_open_recording_reads_bags(realsense: tuple[BagReader, Frame, Frame]) -> None:
    rec = open_recording(str(BAG))
    assert len(rec) == 1 and rec.fps == pytest.approx(6.0, rel=0.01)
    (f,) = list(rec.frames(source="d435"))
    assert f.source == "d435"
    np.testing.assert_array_equal(f.depth, realsense[1].depth)


def _ros2_copy(tmp: Path, storage: str, realsense_frame: Frame, reader: BagReader) -> Path:
    """The RealSense pair as a ROS 2 bag with standard topics, tf_static and frame ids."""
    raw = next(BagReader(BAG, options=BagOptions(align=Align.NONE)).frames())
    s, m = reader.streams, Msgs(True)
    depth_mm = np.rint(np.nan_to_num(raw.depth) * 1000).astype(np.uint16)
    link = np.eye(4)
    link[:3, :3] = [[0, 0, 1], [-1, 0, 0], [0, -1, 0]]  # camera_link -> optical frame rotation
    t_link_color = link @ np.linalg.inv(s.transform)
    tree = m.tf_static([("camera_link", "depth_optical", link),
                        ("camera_link", "color_optical", t_link_color)])
    msgs: list[tuple[str, str, int, Any]] = [
        ("/tf_static", "tf2_msgs/msg/TFMessage", 1, tree),
        ("/camera/color/camera_info", INFO, 2, m.info(2, "color_optical", s.color_intrinsics)),
        ("/camera/depth/camera_info", INFO, 2, m.info(2, "depth_optical", s.depth_intrinsics))]
    c_ns, d_ns = reader.pairs[0].color_ns, reader.pairs[0].depth_ns
    if storage == "sqlite3":  # jpeg color, big-endian depth with padded rows
        ok, jpg = cv2.imencode(".jpg", realsense_frame.bgr())
        assert ok
        msgs += [("/camera/color/image_raw/compressed", "sensor_msgs/msg/CompressedImage", c_ns,
                  m.compressed(c_ns, "color_optical", "rgb8; jpeg compressed bgr8", jpg.tobytes())),
                 ("/camera/depth/image_rect_raw", IMAGE, d_ns,
                  m.image(d_ns, "depth_optical", depth_mm, "16UC1", big=True, pad=6))]
    else:
        rgb = np.ascontiguousarray(realsense_frame.bgr()[..., ::-1])
        msgs += [("/camera/color/image_raw", IMAGE, c_ns, m.image(c_ns, "color_optical", rgb, "rgb8")),
                 ("/camera/depth/image_rect_raw", IMAGE, d_ns,
                  m.image(d_ns, "depth_optical", depth_mm, "mono16"))]
    return write_bag(tmp / f"rs_{storage}", m, msgs, storage=storage)


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_ros2_bags_with_tf_static(tmp_path: Path, storage: str,
                                  realsense: tuple[BagReader, Frame, Frame]) -> None:
    reader, frame, _ = realsense
    path = _ros2_copy(tmp_path, storage, frame, reader)
    bag = BagReader(path)
    assert bag.streams.extrinsic_source == "tf depth_optical -> color_optical"
    np.testing.assert_allclose(bag.streams.transform, reader.streams.transform, atol=1e-9)
    (f,) = list(bag.frames())
    same = np.isclose(f.depth, frame.depth, atol=1e-4) | (np.isnan(f.depth) & np.isnan(frame.depth))
    assert same.mean() > 0.999
    assert len(open_recording(path)) == 1  # the bag folder (metadata.yaml)
    if storage == "mcap":
        np.testing.assert_array_equal(f.color, frame.color)
        (direct,) = list(open_recording(next(path.glob("*.mcap"))).frames())  # the storage file alone
        np.testing.assert_array_equal(direct.depth, f.depth)


def test_color_to_depth_alignment(realsense: tuple[BagReader, Frame, Frame]) -> None:
    reader, *_ = realsense
    (f,) = list(BagReader(BAG, options=BagOptions(align=Align.DEPTH)).frames())
    assert f.intrinsics == reader.streams.depth_intrinsics
    # the color camera's narrower view (55 vs 78 degrees wide) covers (0.52 / 0.82)^2 = 40% of the depth image
    assert 0.3 < (f.color.sum(axis=2) > 0).mean() < 0.45


# ---------------------------------------------------------------- small synthetic bags
def test_ros1_bz2_chunks_and_sync(tmp_path: Path) -> None:
    bag = BagReader(small_bag(tmp_path / "s.bag", storage="bz2"))
    assert [(p.color, p.depth) for p in bag.pairs] == [(0, 0), (1, 1), (2, 2)]  # the late extra is left
    assert bag.fps == pytest.approx(1000 / 33, rel=1e-3)
    frames = list(bag.frames())
    assert [f.sequence for f in frames] == [0, 1, 2]
    assert np.all(frames[0].depth == np.float32(1.0)) and tuple(frames[0].color[0, 0]) == (0, 0, 200)
    with pytest.raises(FormatError, match=r"slop_s=0.001.*4.0 ms apart"):
        BagReader(tmp_path / "s.bag", options=BagOptions(slop_s=0.001))


def test_pair_by_time_is_approximate_time() -> None:
    color = [0, 100, 200, 300, 400]
    depth = [5, 95, 170, 240, 305, 900]  # 170 and 240 compete for 200: the nearer wins
    pairs = pair_by_time(color, depth, slop_ns=30)
    assert [(p.color, p.depth) for p in pairs] == [(0, 0), (1, 1), (2, 2), (3, 4)]
    assert pairs[2].skew_ns == 30
    pairs = pair_by_time(color, depth, slop_ns=20)
    assert [(p.color, p.depth) for p in pairs] == [(0, 0), (1, 1), (3, 4)]
    assert [(p.color, p.depth) for p in pair_by_time([10, 0], [8], slop_ns=20)] == [(0, 0)]  # mutual
    assert pair_by_time([], depth, slop_ns=10) == []


def test_radial_depth_model(tmp_path: Path) -> None:
    path = small_bag(tmp_path / "tof.bag", storage="none")
    (z,) = list(open_recording(path, depth_model="radial").frames())[:1]
    assert z.depth[11, 15] == pytest.approx(1.0, abs=1e-3)  # the centre ray: radial = z
    assert z.depth[0, 0] < 0.9  # off-axis rays are longer than their z
    assert BagReader(path, options=BagOptions(depth_model=DepthModel.RADIAL)).options.depth_model == "radial"


def test_bad_bags(tmp_path: Path) -> None:
    path = small_bag(tmp_path / "ok.bag")
    with pytest.raises(FormatError, match=r"color_topic '/nope' not in the bag.*'/cam/color/image_raw'"):
        BagReader(path, options=BagOptions(color_topic="/nope"))
    with pytest.raises(ValidationError, match=r"depth_topic /cam/color/image_raw: got color images"):
        BagReader(path, options=BagOptions(depth_topic="/cam/color/image_raw"))
    with pytest.raises(FormatError, match=r"no sensor_msgs/CameraInfo for /cam/color/image_raw"):
        BagReader(small_bag(tmp_path / "noinfo.bag", info=False))
    with pytest.raises(FormatError, match=r"no color image topic.*unsupported.*'yuv422'.*accepted"):
        BagReader(small_bag(tmp_path / "yuv.bag", color_enc="yuv422"))
    with pytest.raises(ValidationError, match=r"image_raw encoding: got 'yuv422'; accepted: .*rgb8"):
        BagReader(tmp_path / "yuv.bag", options=BagOptions(color_topic="/cam/color/image_raw"))
    with Writer1(tmp_path / "empty.bag"):
        pass
    with pytest.raises(FormatError, match="empty"):
        open_recording(tmp_path / "empty.bag")
    (tmp_path / "junk.bag").write_bytes(b"not a bag")
    with pytest.raises(FormatError, match="cannot read"):
        BagReader(tmp_path / "junk.bag")
    with pytest.raises(ValidationError, match="slop_s"):
        BagOptions(slop_s=-1)
    with pytest.raises(ValidationError, match="align"):
        BagOptions(align="left")  # type: ignore[arg-type]


# ---------------------------------------------------------------- image decoding
def test_decode_images() -> None:
    m = Msgs(False)
    depth = np.arange(12, dtype=np.uint16).reshape(3, 4) * 300
    arr, kind = decode(m.image(1, "", depth, "16UC1", big=True, pad=3), IMAGE, "/d")
    assert kind == "depth" and np.array_equal(arr, depth)
    f = np.linspace(0.5, 2, 12, dtype=np.float32).reshape(3, 4)
    assert np.array_equal(decode(m.image(1, "", f, "32FC1"), IMAGE, "/d")[0], f)
    rgb = np.random.default_rng(0).integers(0, 255, (3, 4, 3), dtype=np.uint8)
    assert np.array_equal(decode(m.image(1, "", rgb, "rgb8"), IMAGE, "/c")[0], rgb[..., ::-1])
    assert np.array_equal(decode(m.image(1, "", rgb, "bgr8"), IMAGE, "/c")[0], rgb)
    gray, _ = decode(m.image(1, "", rgb[..., 0], "mono8"), IMAGE, "/c")
    assert gray.shape == (3, 4, 3)
    _, png = cv2.imencode(".png", depth)
    head = struct.pack("<iff", 0, 0.0, 0.0)
    msg = SimpleNamespace(format="16UC1; compressedDepth png",
                          data=np.frombuffer(head + png.tobytes(), np.uint8))
    assert np.array_equal(decode(msg, "sensor_msgs/msg/CompressedImage", "/d")[0], depth)
    bare = SimpleNamespace(format="png", data=np.frombuffer(png.tobytes(), np.uint8))
    assert image_kind(bare, "sensor_msgs/msg/CompressedImage", "/d") == "depth"  # 16-bit PNG
    a, b = 1000.0, -100.0  # 32FC1 compressedDepth: quantised inverse depth v = a / d + b
    inv = np.rint(a / f + b).astype(np.uint16)
    _, png = cv2.imencode(".png", inv)
    msg = SimpleNamespace(format="32FC1; compressedDepth png",
                          data=np.frombuffer(struct.pack("<iff", 0, a, b) + png.tobytes(), np.uint8))
    np.testing.assert_allclose(decode(msg, "sensor_msgs/msg/CompressedImage", "/d")[0], f, rtol=0.01)
    bad = m.image(1, "", depth, "16UC1")
    bad.step = 4
    with pytest.raises(ValidationError, match=r"/d image: .*step 4"):
        decode(bad, IMAGE, "/d")


# ---------------------------------------------------------------- TUM folders
def test_tum_folder(tmp_path: Path) -> None:
    (tmp_path / "rgb").mkdir()
    (tmp_path / "depth").mkdir()
    rgb_lines, depth_lines = ["# color images"], ["# depth maps"]
    for i in (1, 2):
        (tmp_path / "rgb" / f"{i}.png").write_bytes((DESK / f"{i}.png").read_bytes())
        (tmp_path / "depth" / f"{i}.png").write_bytes((DESK / f"{i}_depth.png").read_bytes())
        rgb_lines.append(f"{100 + i * 0.04:.6f} rgb/{i}.png")
        depth_lines.append(f"{100 + i * 0.04 + 0.005:.6f} depth/{i}.png")
    (tmp_path / "rgb.txt").write_text("\n".join(rgb_lines) + "\n")
    (tmp_path / "depth.txt").write_text("\n".join(depth_lines) + "\n")
    rec = open_recording(tmp_path)
    frames = list(rec.frames())
    assert len(rec) == 2 and rec.fps == pytest.approx(25.0) and len(frames) == 2
    raw = cv2.imread(str(DESK / "1_depth.png"), cv2.IMREAD_UNCHANGED)
    assert raw is not None
    v, u = np.argwhere(raw > 0)[0]
    assert frames[0].depth[v, u] == pytest.approx(raw[v, u] / 5000.0)
    assert frames[0].timestamp_ns == 100_040_000_000 and frames[0].intrinsics.fx == pytest.approx(517.3)
    k = Intrinsics(520.9, 521.0, 325.1, 249.7, 640, 480)
    (radial, _) = list(open_recording(tmp_path, intrinsics=k, depth_model="radial").frames())
    assert radial.intrinsics == k and radial.depth[v, u] < frames[0].depth[v, u]
