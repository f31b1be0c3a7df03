"""Service settings: one frozen tree, loaded from a TOML file with CLI overrides on top.

``[zenoh]`` describes the session (a JSON5 file passed straight through, plus the usual
flags); ``[service]`` the runtime; ``[pipeline]`` the stages.
"""

from __future__ import annotations

import json
import logging
import os
import re
import socket
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import zenoh

from segmentation.core.errors import ConfigError, RgbdDetectError
from segmentation.core.settings import from_mapping, load_toml
from segmentation.settings_doc import commented_toml
from service.allocator import MAX_KEEP_MB
from service.net.threadnice import MAX_NICE
from service.net.wireheader import MAX_MESSAGE_BYTES
from service.pipeline import PipelineSettings
from service.sinks import SinkSettings

__all__ = ["LOOPBACK_LISTEN", "ZENOH_OVERHEAD_BYTES", "ServiceSettings", "SessionError", "ZenohSettings",
           "load_service_settings", "open_zenoh_session", "service_toml", "zenoh_config"]

log = logging.getLogger("rgbd_detect.service")


class SessionError(RgbdDetectError):
    """A Zenoh session could not be opened: nothing to connect to, a port taken or invalid."""


# zenoh's messages end with the Rust source location (" at /root/.cargo/.../lib.rs:62.")
_RUST_LOCATION = re.compile(r"\s+at\s+/\S+?\.rs:\d+\.?")


#: what Zenoh adds around a payload (key expression, encoding, timestamp, attachment) within the rx
#: limit: more lets a max_bytes frame through under any key, less refuses one with a long key
ZENOH_OVERHEAD_BYTES = 64 * 1024
_RX_MAX_MESSAGE = "transport/link/rx/max_message_size"
_MAX_PROCESSES = 64  # service.worker_processes at most

#: where a session listens (by mode) when neither ``listen`` nor the config file say: loopback
#: only, where Zenoh's own default (tcp/[::]) is every interface; other hosts then reach this one
#: only through an explicit ``--listen`` (or when it connects to them)
LOOPBACK_LISTEN: dict[str, tuple[str, ...]] = {"router": ("tcp/127.0.0.1:7447",),
                                               "peer": ("tcp/127.0.0.1:0",)}
_ZENOH_DEFAULT_LISTEN = zenoh.Config().get_json("listen/endpoints")


def _zenoh_message(err: Exception) -> str:
    return _RUST_LOCATION.sub("", str(err)).strip()


@dataclass(frozen=True, slots=True, kw_only=True)
class ZenohSettings:
    """How the Zenoh session is opened."""

    config_file: str = ""
    """A zenoh JSON5 config file, passed through untouched (TLS, auth, ACL, ...); the flags
    below are applied on top of it."""
    mode: Literal["peer", "client", "router", ""] = ""
    """peer, client or router; empty keeps the file's (or zenoh's default, peer)."""
    connect: tuple[str, ...] = ()
    """Endpoints to connect to, e.g. tcp/127.0.0.1:7447."""
    listen: tuple[str, ...] = ()
    """Endpoints to listen on, e.g. tcp/127.0.0.1:7447 (tcp/0.0.0.0:7447: every interface);
    empty keeps the file's, else loopback only (a peer on a free port, a router on 7447)."""
    multicast: bool = True
    """Multicast scouting; off for loopback tests and networks that forbid it."""


@dataclass(frozen=True, slots=True, kw_only=True)
class ServiceSettings:
    """The service runtime."""

    prefix: str = "rgbd"
    """First chunk(s) of every key expression."""
    instance: str = ""
    """Service id in status and liveliness keys; empty = host name + a random suffix."""
    sources: str = "**"
    """Key expression of the sources this instance serves (``robot1/**``, ``*/head_cam``);
    instances under one prefix split the cameras between them with disjoint ones."""
    workers: int = 2
    """Worker threads; 2 uses both cores of the reference machine, also for one source (as many
    of its frames prepared at once, finished in order).  More threads than cores only add GIL
    contention."""
    worker_processes: int = 0
    """Processes that decode and segment frames (segment, measure, crops), as many frames of
    one source at once, classify and track staying in the workers (then at least processes + 1
    threads); 0 = all in the threads.  Escapes the GIL; costs ~160 MB resident a process and
    ~2 ms of the service's CPU a frame (hand-over)."""
    publish_annotated: bool = False
    """Also publish a JPEG of each frame with boxes and labels (costs ~2 ms a frame)."""
    annotated_quality: int = 80
    """JPEG quality of the annotated frames."""
    latency_window: int = 1000
    """Frames kept per source for the latency percentiles in status."""
    radial_sources: tuple[str, ...] = ()
    """Sources whose depth is radial distance along each ray (time-of-flight sensors); it is
    converted to z-depth on the way in. Others are taken as z-depth."""
    keep_freed_mb: int = 32
    """``serve`` keeps freed blocks up to this size (MB, glibc) for reuse instead of fresh
    kernel pages each frame: 1-1.5 ms less a 640x480 frame, freed memory stays resident;
    0 keeps the C library's defaults (see service/allocator.py)."""
    max_pending_mb: int = 128
    """Frame bytes waiting for a worker, all sources together; beyond it the oldest waiting
    frames are dropped first (counted).  Higher rides out bursts of many cameras, costs memory."""
    max_rss_mb: int = 1024
    """While ``serve``'s resident memory is above this (MB), new frames are refused with a
    ``limit`` error naming ``memory`` (frames already waiting are still served): bounds memory
    under a flood of large frames.  Lower refuses sooner on a small machine; 0 never refuses.
    (A service embedded in another program does not apply it: that program's memory counts.)"""
    release_growth_mb: int = 16
    """Once ``serve``'s resident memory has grown this much (MB) since it last shrank, its free
    memory is handed back to the kernel (glibc malloc_trim, checked every 2 s): a burst of large
    frames leaves no lasting footprint.  Lower shrinks sooner and costs the next frame fresh
    pages more often (1-1.5 ms at 640x480); 0 never releases."""
    max_queries: int = 8
    """``detect`` queries waiting at most; more get a "busy" error reply at once instead of
    a growing backlog (each waiting query holds its frame).  Higher absorbs bursts, costs
    memory and latency."""
    max_sources: int = 64
    """Sources the service keeps state for at a time (tracker, counters, latest objects); a
    new one beyond it is refused unless the longest-idle source has been silent
    ``source_idle_s``.  Higher serves more cameras per instance, bounds memory less."""
    source_idle_s: float = 10.0
    """Silence after which a source's slot may go to a new source while every slot is taken
    (its track state is then forgotten; with a free slot nothing is forgotten): shorter lets
    a new camera in sooner after a burst of names, forgets a paused camera sooner."""
    joining_mb_s: int = 64
    """Frame bytes a second (MB) copied out of Zenoh for sources not admitted yet (admitted by
    their first valid frame), frames and ``detect`` queries, all new sources together; beyond
    it they are refused unread with a ``limit`` error naming ``joining``.  The copy holds the
    GIL (~0.5 ms a MB), so junk under ever new names would otherwise slow the admitted
    cameras: higher admits a new camera sooner during such a flood, lower shields the
    admitted ones more; 0 = no budget.  Admitted sources are never limited by it."""
    transport_nice: int = 10
    """How much nicer (0-19) Zenoh's receiving threads run in ``serve`` (Linux): under a flood of
    large messages the workers get the cores first and a flooding sender is slowed by Zenoh's
    backpressure (service/net/threadnice.py).  Higher shields detection more, and delays the
    intake of frames more while the cores are busy; 0 leaves them as they are."""
    log_path: str = ""
    """Experiment log (.xlsx, .csv or .jsonl) written by ``serve``; empty = none."""
    zenoh: ZenohSettings = field(default_factory=ZenohSettings)
    pipeline: PipelineSettings = field(default_factory=PipelineSettings)
    log: SinkSettings = field(default_factory=SinkSettings)

    def __post_init__(self) -> None:
        if not self.prefix or self.prefix.startswith("/") or self.prefix.endswith("/") \
                or any(c in self.prefix for c in "*$?#"):
            raise ConfigError(f"service.prefix: got {self.prefix!r}; accepted: key chunks like "
                              "'rgbd' or 'lab/rgbd' without wildcards or outer slashes")
        try:
            zenoh.KeyExpr(f"{self.prefix}/{self.sources}/frame")
        except zenoh.ZError as err:
            raise ConfigError(f"service.sources: got {self.sources!r}; accepted: a key expression "
                              "of source chunks, e.g. '**', 'robot1/**' or '*/head_cam'") from err
        if "@" in self.sources:  # <prefix>/@service/... are the service's own keys
            raise ConfigError(f"service.sources: got {self.sources!r}; accepted: chunks without "
                              "'@', e.g. 'robot1/**'")
        for name in ("workers", "max_pending_mb", "max_queries", "max_sources"):
            if (value := getattr(self, name)) < 1:
                raise ConfigError(f"service.{name}: got {value}; accepted: an integer >= 1")
        if isinstance(self.worker_processes, bool) or not isinstance(self.worker_processes, int) \
                or not 0 <= self.worker_processes <= _MAX_PROCESSES:
            raise ConfigError(f"service.worker_processes: got {self.worker_processes!r}; accepted: "
                              f"an integer 0 to {_MAX_PROCESSES} (0 = worker threads only)")
        if isinstance(self.keep_freed_mb, bool) or not 0 <= self.keep_freed_mb <= MAX_KEEP_MB:
            raise ConfigError(f"service.keep_freed_mb: got {self.keep_freed_mb!r}; accepted: an "
                              f"integer 0 to {MAX_KEEP_MB} (0 = the C library's defaults)")
        if isinstance(self.max_rss_mb, bool) or not isinstance(self.max_rss_mb, int) \
                or self.max_rss_mb < 0:
            raise ConfigError(f"service.max_rss_mb: got {self.max_rss_mb!r}; accepted: an integer "
                              ">= 0 (MB; 0 = no limit)")
        if isinstance(self.release_growth_mb, bool) or not isinstance(self.release_growth_mb, int) \
                or self.release_growth_mb < 0:
            raise ConfigError(f"service.release_growth_mb: got {self.release_growth_mb!r}; accepted: "
                              "an integer >= 0 (MB; 0 = never release)")
        if isinstance(self.joining_mb_s, bool) or not isinstance(self.joining_mb_s, int) \
                or self.joining_mb_s < 0:
            raise ConfigError(f"service.joining_mb_s: got {self.joining_mb_s!r}; accepted: an "
                              "integer >= 0 (MB a second; 0 = no budget)")
        if isinstance(self.transport_nice, bool) or not isinstance(self.transport_nice, int) \
                or not 0 <= self.transport_nice <= MAX_NICE:
            raise ConfigError(f"service.transport_nice: got {self.transport_nice!r}; accepted: an "
                              f"integer 0 to {MAX_NICE} (0 = as they are)")
        if not self.source_idle_s >= 1.0:
            raise ConfigError(f"service.source_idle_s: got {self.source_idle_s}; accepted: "
                              "seconds >= 1")
        if not 1 <= self.annotated_quality <= 100:
            raise ConfigError(f"service.annotated_quality: got {self.annotated_quality}; "
                              "accepted: 1 to 100")
        if any(c in self.instance for c in "/*$?#@ "):
            raise ConfigError(f"service.instance: got {self.instance!r}; accepted: one key chunk "
                              "without '/', wildcards, '@' or spaces, e.g. 'lab-pc-1'")
        if not self.instance:
            host = socket.gethostname().split(".")[0] or "host"
            object.__setattr__(self, "instance", f"{host}-{uuid.uuid4().hex[:6]}")


def load_service_settings(path: str | os.PathLike[str] | None,
                          overrides: dict[str, Any] | None = None) -> ServiceSettings:
    """Settings from a TOML file (``[service]`` table holding ``zenoh`` and ``pipeline``
    sub-tables, or those three at the top level), with ``overrides`` merged on top."""
    data: dict[str, Any] = dict(load_toml(path)) if path else {}
    data.pop("ros2", None)  # the ROS 2 bridge's table, read by service.ros2.load_ros2_settings
    if "service" in data:
        svc = dict(data.pop("service"))
        for k in ("zenoh", "pipeline", "log"):
            if k in data:
                svc[k] = data.pop(k)
        if data:
            raise ConfigError(f"{path}: unknown table [{sorted(data)[0]}]; accepted: [service], "
                              "[zenoh], [pipeline]")
        data = svc
    merged = _merge(_renamed_keys(data, path), overrides or {})
    return from_mapping(ServiceSettings, merged, prefix="service.")


def _renamed_keys(data: dict[str, Any], path: str | os.PathLike[str] | None) -> dict[str, Any]:
    """``data`` with ``[pipeline.classifier] predict_percent`` read as ``min_confidence`` (its
    old name, still accepted with a deprecation warning)."""
    pipe = data.get("pipeline")
    if not isinstance(pipe, dict) or not isinstance(clf := pipe.get("classifier"), dict) \
            or "predict_percent" not in clf:
        return data
    if "min_confidence" in clf:
        raise ConfigError(f"{path}: [pipeline.classifier] sets predict_percent and min_confidence; "
                          "accepted: min_confidence only (predict_percent is its old name)")
    log.warning("%s: [pipeline.classifier] predict_percent is deprecated; use min_confidence", path)
    clf = {("min_confidence" if k == "predict_percent" else k): v for k, v in clf.items()}
    return {**data, "pipeline": {**pipe, "classifier": clf}}


def service_toml(settings: ServiceSettings, *, example: bool = False) -> str:
    """``settings`` as a TOML file that ``load_service_settings`` reads back, every setting
    commented with its documentation; ``example`` leaves the instance id empty (generated)."""
    text = commented_toml(settings, tables={"": "service"})
    if example:
        text = text.replace(f"instance = {json.dumps(settings.instance)}", 'instance = ""', 1)
    return text


def _merge(base: dict[str, Any], top: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for k, v in top.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = _merge(out[k], v)
        else:
            out[k] = v
    return out


def zenoh_config(z: ZenohSettings, *, max_message_bytes: int = MAX_MESSAGE_BYTES) -> zenoh.Config:
    """A zenoh.Config from the file (if any) with the flags applied on top.

    Without ``listen`` endpoints from the flags or the file, the session listens on loopback
    only (:data:`LOOPBACK_LISTEN`), not on Zenoh's default of every interface.

    Zenoh's own receive limit (``transport/link/rx/max_message_size``, the largest message it
    reassembles; 1 GiB by default) becomes ``max_message_bytes`` + :data:`ZENOH_OVERHEAD_BYTES`
    (the file's value when that is lower), so the transport drops a larger message while it
    arrives instead of handing it over whole for the service to refuse.
    """
    if z.config_file:
        p = Path(z.config_file)
        if not p.is_file():
            raise ConfigError(f"zenoh.config_file: {p} not found")
        try:
            conf = zenoh.Config.from_file(str(p))
        except zenoh.ZError as err:
            raise ConfigError(f"zenoh.config_file {p}: {_zenoh_message(err)}") from err
    else:
        conf = zenoh.Config()
    try:
        if z.mode:
            conf.insert_json5("mode", json.dumps(z.mode))
        if z.connect:
            conf.insert_json5("connect/endpoints", json.dumps(list(z.connect)))
        if z.listen:
            conf.insert_json5("listen/endpoints", json.dumps(list(z.listen)))
        elif conf.get_json("listen/endpoints") == _ZENOH_DEFAULT_LISTEN:  # nobody chose: loopback
            conf.insert_json5("listen/endpoints", json.dumps(LOOPBACK_LISTEN))
        if not z.multicast:
            conf.insert_json5("scouting/multicast/enabled", "false")
        rx_max = max_message_bytes + ZENOH_OVERHEAD_BYTES
        conf.insert_json5(_RX_MAX_MESSAGE, str(min(rx_max, json.loads(conf.get_json(_RX_MAX_MESSAGE)))))
    except zenoh.ZError as err:
        raise ConfigError(f"zenoh: {_zenoh_message(err)}") from err
    return conf


def open_zenoh_session(z: ZenohSettings, *, max_message_bytes: int = MAX_MESSAGE_BYTES) -> zenoh.Session:
    """Open a session for ``z``; :class:`SessionError` (naming the endpoints) if zenoh refuses.
    Messages over ``max_message_bytes`` (the frame message limit) are dropped by Zenoh on arrival.

    Use the session as a context manager, or close it in ``finally``.
    """
    conf = zenoh_config(z, max_message_bytes=max_message_bytes)
    try:
        return zenoh.open(conf)
    except zenoh.ZError as err:
        where = ", ".join(f"{k} {' '.join(v) if v else '-'}" for k, v in
                          (("connect", z.connect), ("listen", z.listen)))
        mode = z.mode or "peer"
        source = f", config file {z.config_file}" if z.config_file else ""
        raise SessionError(f"zenoh: could not open a {mode} session ({where}{source}): "
                           f"{_zenoh_message(err)}") from err
