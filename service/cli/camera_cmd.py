"""``camera realsense``: publish a RealSense camera's registered frames to ``serve``.

The frames come from :class:`service.camera.realsense.RealsenseCamera` (depth aligned to color
by the SDK, the device's intrinsics, depth scale and timestamps), live or from an SDK-recorded
``.bag`` (``--playback``, the same code path), and go out like ``replay``'s on
``<prefix>/<source>/frame``, 16-bit depth in the device's own depth scale.  See docs/camera.md.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

# the Zenoh session and --timeout flags exactly as replay's (private there: one definition)
from service.cli.service_cmds import add_timeout_flag, add_zenoh_flags, zenoh_from_args
from service.net.publisher import SHM_POOL_MB

__all__ = ["register"]

_SUBSCRIPTIONS_S = 0.2  # what replay waits too: the peers' subscriptions arrive before frame one


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    from service.camera.realsense import DEFAULT_FPS, DEFAULT_HEIGHT, DEFAULT_SOURCE, DEFAULT_WIDTH

    cam = sub.add_parser("camera", help="publish a live camera's frames on the Zenoh network",
                         description="Publish a camera's registered frames to a running "
                         "`rgbd-detect serve`; see docs/camera.md.")
    kinds = cam.add_subparsers(dest="camera_kind", metavar="KIND", required=True)
    p = kinds.add_parser("realsense", help="an Intel RealSense camera (pyrealsense2)",
                         description="An Intel RealSense camera through Intel's SDK (pip install "
                         "'rgbd-detect[realsense]'; needs libusb-1.0-0): depth aligned to color "
                         "by the SDK, the device's intrinsics, depth scale and timestamps.  "
                         "--playback plays an SDK-recorded .bag through the same code path.  "
                         "Stops at --frames, the file's end, or Ctrl-C.")
    which = p.add_mutually_exclusive_group()
    which.add_argument("--serial", default=None, metavar="S",
                       help="the camera's serial number (default: the first connected)")
    which.add_argument("--playback", type=Path, default=None, metavar="FILE.bag",
                       help="play a .bag the RealSense SDK recorded instead of a live camera")
    p.add_argument("--fps", type=int, default=None, metavar="N",
                   help=f"live: the rate asked of the camera (default {DEFAULT_FPS}); "
                   "--playback: the publishing rate (default: the recording's)")
    p.add_argument("--width", type=int, default=DEFAULT_WIDTH, help="live: image width")
    p.add_argument("--height", type=int, default=DEFAULT_HEIGHT, help="live: image height")
    p.add_argument("--frames", type=int, default=0, metavar="N",
                   help="stop after N frames (default 0: until Ctrl-C or the file's end)")
    p.add_argument("--source", default=DEFAULT_SOURCE, metavar="NAME",
                   help=f"source id to publish as: <prefix>/NAME/frame (default {DEFAULT_SOURCE})")
    p.add_argument("--color-encoding", choices=["bgr8", "rgb8", "jpeg", "png"], default="bgr8")
    p.add_argument("--shm-mb", type=int, default=SHM_POOL_MB, metavar="MB",
                   help=f"Zenoh shared memory for frames in flight (default {SHM_POOL_MB}; "
                   "0 = plain bytes)")
    add_timeout_flag(p)
    add_zenoh_flags(p)
    p.set_defaults(handler=run_realsense)


def run_realsense(args: argparse.Namespace) -> int:
    from service.camera.realsense import DEFAULT_FPS, RealsenseCamera, RealsenseOptions
    from service.net.client import reached_session
    from service.net.publisher import FramePublisher

    camera = RealsenseCamera(options=RealsenseOptions(
        serial=args.serial, playback=args.playback, width=args.width, height=args.height,
        fps=DEFAULT_FPS if args.fps is None else args.fps, frames=args.frames,
        source=args.source))
    # a live camera sets its own pace; a playback (not in real time) is paced here
    fps = None if args.playback is None else float(args.fps or camera.fps)
    prefix = args.prefix or "rgbd"
    sent = 0
    with reached_session(zenoh_from_args(args), timeout=args.timeout) as session:
        time.sleep(_SUBSCRIPTIONS_S)
        publisher = FramePublisher(session, prefix=prefix, shm_mb=args.shm_mb)
        print(f"camera {camera.name}: publishing on {prefix}/{args.source}/frame "
              "(Ctrl-C stops)", flush=True)
        t0 = time.monotonic()
        try:
            for frame in camera.frames():
                publisher.publish(frame, color_encoding=args.color_encoding,
                                  depth_scale=camera.info.depth_scale)
                sent += 1
                delay = t0 + sent / fps - time.monotonic() if fps else 0.0
                if delay > 0:
                    time.sleep(delay)
        except KeyboardInterrupt:
            pass
    info = camera.info
    k = info.intrinsics
    print(f"published {sent} frames from {info.device} {info.serial} ({camera.name}) on "
          f"{prefix}/{args.source}/frame: "
          + (f"{k.width}x{k.height} fx {k.fx:.1f}, " if k else "")
          + f"depth scale {info.depth_scale:.6g} m, timestamps {info.timestamp_domain or '-'}"
          + (f"; {info.incomplete} framesets without depth or color skipped"
             if info.incomplete else ""))
    return 0
