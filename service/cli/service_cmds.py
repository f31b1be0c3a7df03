"""``serve``, ``replay``, ``watch`` and ``status``: the networked commands."""

from __future__ import annotations

import argparse
import json
import logging
import signal
import threading
import time
from pathlib import Path
from types import FrameType
from typing import Any

from service.cli.classifier_args import add_min_confidence_flag
from service.cli.recording_args import add_recording_flags, open_from_args
from service.net.client import PEER_TIMEOUT_S
from service.net.publisher import SHM_POOL_MB

__all__ = ["add_timeout_flag", "add_zenoh_flags", "register", "zenoh_from_args", "zenoh_overrides"]


def add_zenoh_flags(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("zenoh session")
    g.add_argument("--zenoh-config", metavar="FILE.json5", default=None,
                   help="zenoh JSON5 config, passed through (TLS, auth, ACL, ...: docs/security.md)")
    g.add_argument("--mode", choices=["peer", "client", "router"], default=None)
    g.add_argument("--connect", action="append", default=None, metavar="ENDPOINT",
                   help="endpoint to connect to, e.g. tcp/127.0.0.1:7447 (repeatable)")
    g.add_argument("--listen", action="append", default=None, metavar="ENDPOINT",
                   help="endpoint to listen on, e.g. tcp/0.0.0.0:7447 for every interface "
                   "(repeatable; default: the config file's, else loopback only, docs/security.md)")
    g.add_argument("--no-multicast", action="store_true", help="disable multicast scouting")
    p.add_argument("--prefix", default=None, help="key expression prefix (default rgbd)")


def add_timeout_flag(p: argparse.ArgumentParser, *, also: str = "") -> None:
    p.add_argument("--timeout", type=float, default=PEER_TIMEOUT_S, metavar="S",
                   help=f"seconds to wait for a Zenoh peer or router{also} before failing "
                   f"(default {PEER_TIMEOUT_S:g})")


def zenoh_overrides(args: argparse.Namespace) -> dict[str, Any]:
    z: dict[str, Any] = {}
    if args.zenoh_config:
        z["config_file"] = args.zenoh_config
    if args.mode:
        z["mode"] = args.mode
    if args.connect:
        z["connect"] = list(args.connect)
    if args.listen:
        z["listen"] = list(args.listen)
    if args.no_multicast:
        z["multicast"] = False
    return z


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser("serve", help="run the detection service on the Zenoh network",
                       description="Subscribe to <prefix>/<sources>/frame (all sources by "
                       "default), publish detections; SIGINT/SIGTERM finish the frame in flight, "
                       "flush sinks and exit 0.")
    p.add_argument("--config", type=Path, default=None, help="service TOML file")
    p.add_argument("--model", default=None,
                   help="classifier: an ONNX file or a shipped model's name, default (fruit outline "
                   "photos; the default) or tabletop (the generated scenes' objects)")
    p.add_argument("--preset", choices=["rgbd", "seed"], default=None, help="segmentation preset")
    add_min_confidence_flag(p, help="confidence (0 to 1) below which the class is 'unknown' "
                            "(default: the model's calibrated threshold, 0.4 for a model "
                            "without one)")
    p.add_argument("--workers", type=int, default=None, help="worker threads (default 2)")
    p.add_argument("--worker-processes", type=int, default=None, metavar="N",
                   help="processes that decode and segment frames (default 0: in the threads)")
    p.add_argument("--sources", default=None, metavar="KEYEXPR",
                   help="sources this instance serves (default **: all); instances under one "
                   "prefix split cameras with disjoint ones, e.g. 'robot1/**'")
    p.add_argument("--annotated", action="store_true", help="also publish annotated JPEGs")
    p.add_argument("--save-config", type=Path, default=None, metavar="FILE.toml",
                   help="write the effective config here (every setting, commented)")
    p.add_argument("--print-config", action="store_true",
                   help="print the effective config (every setting, commented) and exit")
    p.add_argument("--ros2", type=Path, default=None, metavar="ROS2.toml",
                   help="also speak ROS 2 (rmw_zenoh or zenoh-bridge-ros2dds keys): sensor_msgs "
                   "Image/CameraInfo in, vision_msgs Detection3DArray out; see docs/ros2.md")
    p.add_argument("--log", type=Path, default=None, metavar="RUN.xlsx",
                   help="experiment log: .xlsx (crash-safe workbook), .csv or .jsonl; the "
                   "effective config is saved beside it")
    add_zenoh_flags(p)
    p.set_defaults(handler=run_serve)

    p = sub.add_parser("replay", help="publish a recording's frames on the Zenoh network",
                       description="Publish a recording (our folder format, a TUM RGB-D folder, "
                       "or synthetic[:SEED[:FRAMES]]) at its own rate or --fps.")
    p.add_argument("source_path", metavar="SOURCE", help="recording folder or synthetic[:SEED[:N]]")
    p.add_argument("--fps", type=float, default=None, help="rate (default: the recording's)")
    p.add_argument("--loop", action="store_true", help="start again at the end")
    p.add_argument("--as-source", default=None, help="source id to publish as")
    p.add_argument("--color-encoding", choices=["bgr8", "rgb8", "jpeg", "png"], default="bgr8")
    p.add_argument("--depth-encoding", choices=["16UC1", "32FC1", "png16"], default="16UC1")
    p.add_argument("--shm-mb", type=int, default=SHM_POOL_MB, metavar="MB",
                   help=f"Zenoh shared memory for frames in flight (default {SHM_POOL_MB}; "
                   "0 = plain bytes); see docs/protocol.md section 10")
    add_timeout_flag(p)
    add_recording_flags(p)
    add_zenoh_flags(p)
    p.set_defaults(handler=run_replay)

    p = sub.add_parser("watch", help="live terminal table of detections per source",
                       description="Per source: frames/s, service latency, errors; then its "
                       "objects (id, class, score, distance, state, speed).  Redraws in place on "
                       "a terminal; to a pipe or file, prints each message once as it arrives.")
    p.add_argument("--seconds", type=float, default=0.0, help="stop after this long (0 = never)")
    add_timeout_flag(p)
    add_zenoh_flags(p)
    p.set_defaults(handler=run_watch)

    p = sub.add_parser("status", help="query the status of every live service instance",
                       description="Every live instance under the prefix (from its liveliness "
                       "token) with its per-source counts and latency.")
    add_timeout_flag(p, also=", then for instances to answer,")
    p.add_argument("--json", action="store_true", help="print the raw status JSON")
    add_zenoh_flags(p)
    p.set_defaults(handler=run_status)


def _service_settings(args: argparse.Namespace) -> Any:
    from service.net.config import load_service_settings

    o: dict[str, Any] = {"zenoh": zenoh_overrides(args)}
    pipe: dict[str, Any] = {}
    if args.prefix:
        o["prefix"] = args.prefix
    if args.workers is not None:
        o["workers"] = args.workers
    if args.worker_processes is not None:
        o["worker_processes"] = args.worker_processes
    if args.sources:
        o["sources"] = args.sources
    if args.annotated:
        o["publish_annotated"] = True
    if args.model:
        pipe.setdefault("classifier", {})["model"] = args.model
    if args.min_confidence is not None:
        pipe.setdefault("classifier", {})["min_confidence"] = args.min_confidence
    if args.preset:
        pipe["segment"] = {"preset": args.preset}
    if pipe:
        o["pipeline"] = pipe
    if getattr(args, "log", None):
        o["log_path"] = str(args.log)
    return load_service_settings(args.config, o)


def run_serve(args: argparse.Namespace) -> int:
    from segmentation.core.settings import atomic_write_text, to_mapping
    from service.allocator import keep_freed_blocks
    from service.net.config import open_zenoh_session, service_toml
    from service.net.node import DetectionService
    from service.pipeline import Pipeline
    from service.sinks import open_sink, totals_from_stats

    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(message)s")
    settings = _service_settings(args)
    if args.print_config:
        print(service_toml(settings), end="")
        return 0
    done = threading.Event()  # set by SIGINT/SIGTERM, also while the model is still loading

    def on_signal(signum: int, _frame: FrameType | None) -> None:
        done.set()

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    effective = to_mapping(settings)
    # at debug: one line of every setting drowned the log (--print-config, --save-config and
    # --log's RUN.config.toml give it as a commented file)
    logging.getLogger("rgbd_detect.service").debug("effective config: %s", json.dumps(effective))
    if args.save_config:
        atomic_write_text(args.save_config, service_toml(settings))
    keep_freed_blocks(settings.keep_freed_mb)
    pipeline = Pipeline(settings.pipeline)
    with open_zenoh_session(settings.zenoh) as session:  # first: a refused one leaves no log
        sink = None
        if settings.log_path:
            atomic_write_text(Path(settings.log_path + ".config.toml"), service_toml(settings))
            sink = open_sink(settings.log_path, settings=settings.log,
                             run_info={"config": effective, "model": pipeline.model_card})
        svc = DetectionService(settings, pipeline=pipeline, session=session,
                               sinks=[sink] if sink else [], owns_process=True)
        try:
            with svc:
                _serve_until(done, svc, sink, args.ros2)
        finally:
            if sink is not None:  # after the workers stopped: every detection is in the log
                sink.close(totals_from_stats(svc.stats.totals()))
                for note in sink.health().notes:  # e.g. where lines the disk refused were saved
                    print(f"log: {note}", flush=True)
    print(json.dumps(svc.stats.totals()), flush=True)
    return 0


def _serve_until(done: threading.Event, svc: Any, sink: Any, ros2: Path | None) -> None:
    """Serve (and bridge ROS 2) until ``done``, copying the counters into the log and its
    health into the status meanwhile (a failing log is told once on the errors keys)."""
    from service.allocator import Releaser
    from service.cli.sink_watch import LOG_ERROR_KIND, SinkWatch
    from service.net.messages import refusal_json

    def publish(source: str, message: str) -> None:
        svc.session.put(f"{svc.prefix}/{source}/errors", refusal_json(source, LOG_ERROR_KIND, message))

    watch = SinkWatch(sink, sink_name(sink)) if sink is not None else None
    bridge = _ros2_bridge(ros2, svc)
    card = svc.pipeline.model_card
    model = (f"model {card['path']} knows {', '.join(map(str, card['classes']))}" if card
             else "no classifier")
    print(f"serving {svc.prefix}/{svc.settings.sources}/frame as {svc.settings.instance}"
          + (" (+ ROS 2)" if bridge else "") + f"; {model}", flush=True)
    releaser = Releaser(growth_mb=svc.settings.release_growth_mb)
    try:
        while not done.wait(_TOTALS_EVERY_S):
            releaser.maybe_release()  # after a burst of large frames: shrink back
            if watch is not None:
                copy_totals(sink, svc.stats)
                watch.check(svc.stats, publish)
        print("stopping: finishing frames in flight", flush=True)
    finally:
        if bridge is not None:
            bridge.stop()


def copy_totals(sink: Any, stats: Any) -> bool:
    """Copy the service's frame counters into the log (``sink.set_totals``); a failing log (a
    full disk, a deleted file) is counted in the status' ``sink_errors`` and logged, never
    raised: logging must not stop detection.  Returns whether the copy succeeded."""
    from service.sinks import totals_from_stats

    try:
        sink.set_totals(totals_from_stats(stats.totals()))
    except Exception as err:  # any sink failure (OSError, a closed workbook...): count, go on
        name = sink_name(sink)
        n = stats.sink_failed(name, f"{type(err).__name__}: {err}")
        if n == 1 or n % _LOG_SINK_ERRORS_EVERY == 0:
            logging.getLogger("rgbd_detect.service").error(
                "log %s: the frame counters could not be written (%d time(s)): %s", name, n, err,
                exc_info=n == 1)
        return False
    return True


def sink_name(sink: Any) -> str:
    """A log's name in the status: its path (as the service names it on a failed write)."""
    return str(getattr(sink, "path", type(sink).__name__))


def _ros2_bridge(path: Path | None, svc: Any) -> Any:
    """The ROS 2 bridge on the service's session and pipeline, started (None without --ros2)."""
    if path is None:
        return None
    from service.net.ros2_bridge import Ros2Bridge
    from service.ros2 import load_ros2_settings

    return Ros2Bridge(load_ros2_settings(path), session=svc.session, pipeline=svc.pipeline,
                      sinks=svc.sinks).start()


_TOTALS_EVERY_S = 2.0  # how often serve copies the frame counters into the log's Run sheet
_LOG_SINK_ERRORS_EVERY = 100  # a failing log is logged the first time and every 100th


def zenoh_from_args(args: argparse.Namespace) -> Any:
    from segmentation.core.settings import from_mapping
    from service.net.config import ZenohSettings

    return from_mapping(ZenohSettings, zenoh_overrides(args), prefix="zenoh.")


def run_replay(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from service.net.client import reached_session
    from service.net.publisher import FramePublisher
    rec = open_from_args(args, args.source_path)
    fps = args.fps or rec.fps
    prefix = args.prefix or "rgbd"
    sent = 0
    with reached_session(zenoh_from_args(args), timeout=args.timeout) as session:
        time.sleep(0.2)  # let the peers' subscriptions arrive before the first frame
        publisher = FramePublisher(session, prefix=prefix, shm_mb=args.shm_mb)
        while True:
            t0 = time.monotonic()
            for i, frame in enumerate(tqdm(rec.frames(source=args.as_source), total=len(rec),
                                           desc=f"replay {rec.name}", unit="frame")):
                publisher.publish(frame, color_encoding=args.color_encoding,
                                  depth_encoding=args.depth_encoding)
                sent += 1
                delay = t0 + (i + 1) / fps - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
            if not args.loop:
                break
    print(f"published {sent} frames at {fps:.1f} fps on {prefix}/<source>/frame")
    return 0


def run_watch(args: argparse.Namespace) -> int:
    import sys

    from service.net.client import reached_session, subscribe_detections, subscribe_errors
    from service.watch import WatchBoard

    board = WatchBoard()
    prefix = args.prefix or "rgbd"
    end = time.monotonic() + args.seconds if args.seconds else float("inf")
    redraw = sys.stdout.isatty()  # a terminal: redraw in place; a pipe or file: each message once
    with reached_session(zenoh_from_args(args), timeout=args.timeout) as session:
        subs = [subscribe_detections(session, board.detections, prefix=prefix),
                subscribe_errors(session, board.error, prefix=prefix)]
        try:
            while time.monotonic() < end:
                time.sleep(_WATCH_REFRESH_S)
                if redraw:
                    print("\x1b[2J\x1b[H" + board.render(), flush=True)
                elif text := board.new_messages():
                    print(text, flush=True)
        except KeyboardInterrupt:
            pass
        finally:
            for sub in subs:
                sub.undeclare()  # type: ignore[no-untyped-call]
    return 0


_WATCH_REFRESH_S = 0.5  # watch redraws this often; faster flickers, slower lags


def run_status(args: argparse.Namespace) -> int:
    from service.net.client import list_services, reached_session, status, where

    prefix = args.prefix or "rgbd"
    zenoh_settings = zenoh_from_args(args)
    with reached_session(zenoh_settings, timeout=args.timeout) as session:
        time.sleep(0.2)
        alive = list_services(session, prefix=prefix, timeout=args.timeout)
        info = status(session, prefix=prefix, timeout=args.timeout)
    if args.json:
        print(json.dumps(info, indent=2))
        return 0 if info else 1
    print(f"{len(alive)} live instance(s) under {prefix} at {where(zenoh_settings)}: "
          f"{', '.join(alive) or '-'}")
    for s in info:
        print(f"\n{s['instance']}  up {s['uptime_s']:.0f} s  model {s['model'].get('architecture', '-')}")
        for src, st in s["sources"].items():
            print(f"  {src:<24} in {st['frames_in']:>6} out {st['frames_out']:>6} "
                  f"dropped {st['dropped']:>5} rejected {st['rejected']:>4} "
                  f"p50 {st['latency_ms_p50'] or 0:.1f} ms p99 {st['latency_ms_p99'] or 0:.1f} ms")
            if st.get("rejected") and st.get("last_error"):
                print(f"    last error: {st['last_error']}")
        if s.get("queries"):
            print(f"  detect queries: {s['queries']} ({s.get('query_errors', 0)} errors, "
                  f"{s.get('queries_waiting', 0)} waiting)")
        for path, e in s.get("sink_errors", {}).items():
            state = "LOG FAILING" if e.get("failing", True) else "LOG RECOVERED"
            print(f"  {state} {path}: {e['errors']} writes failed, last: {e['last_error']}"
                  + (f"; {e['backlog_bytes']} bytes waiting" if e.get("failing") else ""))
            for note in e.get("notes", []):
                print(f"    {note}")
    return 0 if info else 1
