"""Publish synthetic RGB-D frames to an rgbd-detect service and print the detections.

This client is written from docs/protocol.md alone, to show that the document is enough
to talk to the service: it uses numpy and zenoh only (OpenCV just for the optional JPEG or
PNG encodings) and imports nothing from rgbd-detect.  A C++ or Rust client does the same.

    python examples/publish_frames.py --connect tcp/127.0.0.1:7447 --prefix rgbd \\
        --source demo_cam --frames 20 --fps 10

The scene is a table seen from above at 45 degrees with three boxes, one of them sliding.
Exit status: 0 when at least one detections message came back, 1 otherwise.
"""

from __future__ import annotations

import argparse
import json
import math
import queue
import struct
import sys
import time
from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import NDArray

# ---------------------------------------------------------------- the frame message (protocol.md)

MAGIC = b"RGBD"
VERSION = 1
PREAMBLE = struct.Struct("<4sHI")  # magic, version uint16 LE, header length uint32 LE
COLOR_ENCODINGS = ("bgr8", "rgb8", "jpeg", "png")
DEPTH_ENCODINGS = ("16UC1", "32FC1", "png16")
UINT16_MAX = 65535


def _cv2_encode(ext: str, image: NDArray[Any]) -> bytes:
    import cv2  # only needed for the compressed encodings

    ok, buf = cv2.imencode(ext, image)
    if not ok:
        raise RuntimeError(f"OpenCV could not encode {ext}")
    return bytes(buf.tobytes())


def encode_frame_message(
    color_bgr: NDArray[np.uint8], depth_m: NDArray[np.floating[Any]], *,
    fx: float, fy: float, cx: float, cy: float, sequence: int, stamp_ns: int,
    color_encoding: str = "bgr8", depth_encoding: str = "16UC1", depth_scale: float = 0.001,
    distortion: list[float] | None = None, pose: list[float] | None = None,
    frame_id: str | None = None,
) -> bytes:
    """One frame message: color (H, W, 3) BGR uint8, depth (H, W) metres (0 or NaN = no reading)."""
    height, width = depth_m.shape
    if color_bgr.shape != (height, width, 3) or color_bgr.dtype != np.uint8:
        raise ValueError("color must be (H, W, 3) uint8 with the depth's H and W")
    if color_encoding == "bgr8":
        color = np.ascontiguousarray(color_bgr).tobytes()  # row-major, tightly packed
    elif color_encoding == "rgb8":
        color = np.ascontiguousarray(color_bgr[:, :, ::-1]).tobytes()
    elif color_encoding in ("jpeg", "png"):
        color = _cv2_encode(".jpg" if color_encoding == "jpeg" else ".png", color_bgr)
    else:
        raise ValueError(f"color_encoding must be one of {COLOR_ENCODINGS}")

    metres = np.where(np.isfinite(depth_m) & (depth_m > 0), depth_m, 0.0)  # 0 = no reading
    depth_decl: dict[str, Any] = {"encoding": depth_encoding, "width": width, "height": height}
    if depth_encoding == "32FC1":
        depth = metres.astype("<f4").tobytes()  # little-endian float32 metres
    elif depth_encoding in ("16UC1", "png16"):
        units = np.rint(metres / depth_scale)
        if units.max() > UINT16_MAX:
            raise ValueError("depth / depth_scale exceeds 65535: use a larger scale or 32FC1")
        depth_decl["scale"] = depth_scale  # metres per unit
        if depth_encoding == "16UC1":
            depth = units.astype("<u2").tobytes()  # little-endian uint16
        else:
            depth = _cv2_encode(".png", units.astype(np.uint16))  # 16-bit grayscale PNG
    else:
        raise ValueError(f"depth_encoding must be one of {DEPTH_ENCODINGS}")
    depth_decl["bytes"] = len(depth)

    intrinsics: dict[str, Any] = {"fx": fx, "fy": fy, "cx": cx, "cy": cy, "width": width, "height": height}
    if distortion:
        intrinsics["distortion"] = distortion
    header: dict[str, Any] = {
        "sequence": sequence, "stamp_ns": stamp_ns, "intrinsics": intrinsics,
        "color": {"encoding": color_encoding, "width": width, "height": height, "bytes": len(color)},
        "depth": depth_decl,
    }
    if pose is not None:
        header["pose"] = pose  # 16 numbers, row-major camera-to-world
    if frame_id is not None:
        header["frame_id"] = frame_id
    header_bytes = json.dumps(header).encode("utf-8")
    return PREAMBLE.pack(MAGIC, VERSION, len(header_bytes)) + header_bytes + color + depth


# ---------------------------------------------------------------- a synthetic scene

CAMERA_HEIGHT_M = 0.8  # above the table
CAMERA_PITCH_RAD = math.radians(45.0)  # looking down
#: boxes on the table: centre (lateral, forward along the table), size (lateral, forward, up) in
#: metres, BGR color; the last one slides sideways over time
BOXES = (
    ((-0.22, 0.85), (0.14, 0.12, 0.10), (40, 40, 200)),
    ((0.20, 0.95), (0.12, 0.16, 0.14), (200, 120, 30)),
    ((0.00, 0.70), (0.10, 0.10, 0.08), (40, 170, 60)),
)
SLIDE_SPEED_MPS = 0.05
SIDE_SHADE = 0.65  # side faces are darker than top faces
TABLE_BGR = (90, 120, 150)
COLOR_NOISE = 6.0  # sensor-like noise, grey levels


def default_intrinsics(width: int, height: int) -> tuple[float, float, float, float]:
    """fx, fy, cx, cy of a ~62 degree horizontal field of view."""
    f = 0.82 * width
    return f, f, (width - 1) / 2.0, (height - 1) / 2.0


def make_scene(width: int, height: int, *, t: float,
               seed: int = 0) -> tuple[NDArray[np.uint8], NDArray[np.float32]]:
    """Color (BGR uint8) and depth (float32 z-depth, metres) of the table scene at time ``t`` s.

    Each pixel's ray r = (xn, yn, 1) is intersected with the table plane and the boxes; since
    r has z = 1, the ray parameter of the nearest hit is the pixel's z-depth.
    """
    fx, fy, cx, cy = default_intrinsics(width, height)
    xn, yn = np.meshgrid((np.arange(width) - cx) / fx, (np.arange(height) - cy) / fy)
    cos_p, sin_p = math.cos(CAMERA_PITCH_RAD), math.sin(CAMERA_PITCH_RAD)
    # the ray in table axes: lateral (= camera x), forward along the table, up
    ray = (xn, cos_p - sin_p * yn, -(cos_p * yn + sin_p))
    with np.errstate(divide="ignore", invalid="ignore"):
        depth = np.where(ray[2] < 0, -CAMERA_HEIGHT_M / ray[2], 0.0)  # table; 0 above the horizon
    rng = np.random.default_rng(seed)
    shade = np.zeros((height, width), np.float64)  # 0 table, 1 box top, SIDE_SHADE box side
    which = np.full((height, width), -1)
    for i, ((lateral, forward), size, _) in enumerate(BOXES):
        if i == len(BOXES) - 1:
            lateral += SLIDE_SPEED_MPS * t
        lo = (lateral - size[0] / 2, forward - size[1] / 2, -CAMERA_HEIGHT_M)
        hi = (lateral + size[0] / 2, forward + size[1] / 2, -CAMERA_HEIGHT_M + size[2])
        t_near, t_far = np.zeros_like(xn), np.full_like(xn, np.inf)
        top = np.zeros(xn.shape, bool)
        with np.errstate(divide="ignore", invalid="ignore"):
            for axis in range(3):  # slab method
                t1, t2 = lo[axis] / ray[axis], hi[axis] / ray[axis]
                entry = np.fmin(t1, t2)
                top = np.where(entry > t_near, axis == 2, top)
                t_near, t_far = np.fmax(t_near, entry), np.fmin(t_far, np.fmax(t1, t2))
        hit = (t_far >= t_near) & (t_near > 0) & ((depth == 0) | (t_near < depth))
        depth = np.where(hit, t_near, depth)
        shade = np.where(hit, np.where(top, 1.0, SIDE_SHADE), shade)
        which = np.where(hit, i, which)
    color = np.empty((height, width, 3), np.float64)
    color[:] = TABLE_BGR
    for i, (*_, bgr) in enumerate(BOXES):
        mask = which == i
        color[mask] = np.outer(shade[mask], bgr)
    color += rng.normal(0.0, COLOR_NOISE, color.shape)
    return np.clip(color, 0, 255).astype(np.uint8), depth.astype(np.float32)


# ---------------------------------------------------------------- zenoh client


def check_source(source: str) -> str:
    """A source is one or more key chunks: no empty chunk, no wildcard, no leading '@'."""
    chunks = source.split("/")
    if not source or any(not c or c.startswith("@") or any(ch in c for ch in "*$?#") for c in chunks):
        raise argparse.ArgumentTypeError(f"invalid source {source!r}")
    return source


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--connect", default="tcp/127.0.0.1:7447", help="Zenoh endpoint (service or router)")
    p.add_argument("--mode", default="peer", choices=("peer", "client"), help="Zenoh session mode")
    p.add_argument("--prefix", default="rgbd", help="key prefix the service uses")
    p.add_argument("--source", default="demo_cam", type=check_source, help="source id, e.g. robot1/head_cam")
    p.add_argument("--frames", type=int, default=20, help="frames to publish")
    p.add_argument("--fps", type=float, default=10.0, help="publishing rate")
    p.add_argument("--width", type=int, default=640)
    p.add_argument("--height", type=int, default=480)
    p.add_argument("--color-encoding", default="bgr8", choices=COLOR_ENCODINGS)
    p.add_argument("--depth-encoding", default="16UC1", choices=DEPTH_ENCODINGS)
    p.add_argument("--wait", type=float, default=3.0, help="seconds to wait for the last detections")
    args = p.parse_args(argv)
    if args.frames < 1 or args.fps <= 0 or args.width < 1 or args.height < 1:
        p.error("--frames, --fps, --width and --height must be positive")
    return args


def _metres(value: float | None) -> str:
    return "?" if value is None else f"{value:.2f} m"  # null = no depth reading


def describe_detections(payload: bytes) -> str:
    """One line per detections message (parsed with json alone)."""
    msg = json.loads(payload)
    latency_ms = (time.time_ns() - msg["stamp_ns"]) / 1e6
    objects = ", ".join(f"{d['class_name']}#{d['id']} {_metres(d['distance_m'])} {d['state']}"
                        for d in msg["detections"])
    return f"seq {msg['sequence']:4d}: {len(msg['detections'])} objects, {latency_ms:6.1f} ms  [{objects}]"


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    import zenoh

    config = zenoh.Config()
    config.insert_json5("mode", json.dumps(args.mode))
    config.insert_json5("connect/endpoints", json.dumps([args.connect]))
    config.insert_json5("scouting/multicast/enabled", "false")
    base = f"{args.prefix}/{args.source}"
    inbox: queue.Queue[tuple[str, bytes]] = queue.Queue()  # callbacks only enqueue

    fx, fy, cx, cy = default_intrinsics(args.width, args.height)
    answered = 0
    with zenoh.open(config) as session:  # closing the session undeclares everything below
        subscribers = [session.declare_subscriber(f"{base}/{kind}", _enqueue(inbox, kind))
                       for kind in ("detections", "errors")]  # kept referenced while publishing
        publisher = session.declare_publisher(f"{base}/frame")
        period = 1.0 / args.fps
        start = time.monotonic()
        for seq in range(args.frames):
            color, depth = make_scene(args.width, args.height, t=seq * period, seed=seq)
            publisher.put(encode_frame_message(
                color, depth, fx=fx, fy=fy, cx=cx, cy=cy, sequence=seq, stamp_ns=time.time_ns(),
                color_encoding=args.color_encoding, depth_encoding=args.depth_encoding,
                frame_id=args.source.replace("/", "_") + "_optical"))
            answered += drain(inbox, timeout=max(0.0, start + (seq + 1) * period - time.monotonic()))
        deadline = time.monotonic() + args.wait
        while answered < args.frames and time.monotonic() < deadline:
            answered += drain(inbox, timeout=deadline - time.monotonic(), once=True)
        del subscribers
    print(f"{answered} of {args.frames} frames answered on {base}/detections")
    return 0 if answered else 1


def _enqueue(inbox: queue.Queue[tuple[str, bytes]], kind: str) -> Callable[[Any], None]:
    """A subscriber callback that only copies the payload out (zenoh threads do no work)."""

    def callback(sample: Any) -> None:
        inbox.put((kind, sample.payload.to_bytes()))

    return callback


def drain(inbox: queue.Queue[tuple[str, bytes]], *, timeout: float, once: bool = False) -> int:
    """Print what arrived until ``timeout`` seconds pass (or after one message if ``once``)."""
    deadline = time.monotonic() + timeout
    count = 0
    while True:
        try:
            kind, payload = inbox.get(timeout=max(0.0, deadline - time.monotonic()))
        except queue.Empty:
            return count
        if kind == "detections":
            count += 1
            print(describe_detections(payload))
        else:
            err = json.loads(payload)
            print(f"rejected seq {err.get('sequence')}: {err.get('message')}", file=sys.stderr)
        if once:
            return count


if __name__ == "__main__":
    sys.exit(main())
