"""The ROS 2 side of the service: camera topics in, vision_msgs detections out, over Zenoh.

``Ros2Bridge`` subscribes a camera's color image, depth image and camera info (CDR, in the
rmw_zenoh or zenoh-bridge-ros2dds key style), pairs them by header stamp, runs the pipeline
on the newest complete set and publishes ``vision_msgs/Detection3DArray`` and
``Detection2DArray`` with the color image's stamp and frame_id.  It runs beside the
DetectionService in the same process on the same zenoh session::

    with Ros2Bridge(load_ros2_settings("ros2.toml"), session=svc.session,
                    pipeline=svc.pipeline, sinks=svc.sinks):
        svc.wait()

Zenoh callbacks only peek the stamp and queue the bytes; one worker thread decodes, detects
and publishes, so a slow frame never blocks Zenoh and a backlog never builds (newest wins).
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import cv2
import numpy as np
import zenoh

from segmentation.core.errors import FormatError, RgbdDetectError
from segmentation.frame import Frame
from service.detections import Detections
from service.ros2 import cdr
from service.ros2.keys import (
    Attachment,
    KeyStyle,
    fully_qualified,
    gid_for,
    liveliness_key,
    subscription_key,
    topic_key,
)
from service.ros2.settings import Ros2Settings
from service.ros2.sync import ApproximateSync, Matched, Stamped, Stream
from service.sinks import Sink

__all__ = ["Ros2Bridge", "Ros2Stats"]

log = logging.getLogger("rgbd_detect.ros2")

Detector = Callable[[Frame], Detections]

_TYPES = {Stream.COLOR: cdr.IMAGE, Stream.DEPTH: cdr.IMAGE, Stream.INFO: cdr.CAMERA_INFO}
_NODE_ID = 0
_MS_PER_NS = 1e-6


@dataclass
class Ros2Stats:
    """Counters of one bridge (read with :meth:`Ros2Bridge.status`)."""

    received: dict[str, int] = field(default_factory=lambda: {s.value: 0 for s in Stream})
    lost: int = 0
    """Messages missing from rmw_zenoh sequence numbers (per publisher GID)."""
    bad_attachments: int = 0
    matched: int = 0
    published: int = 0
    rejected: int = 0
    last_error: str = ""
    last_latency_ms: float = 0.0
    """Arrival of the color image to publication of its detections."""


@dataclass
class _Output:
    msgtype: str
    topic: str
    key: str
    publisher: zenoh.Publisher
    gid: bytes
    sequence: int = 0


class Ros2Bridge:
    """Run with ``with Ros2Bridge(settings, session=..., pipeline=...):`` (or ``start``/``stop``)."""

    def __init__(self, settings: Ros2Settings, *, session: zenoh.Session, pipeline: Detector,
                 sinks: Sequence[Sink] = ()) -> None:
        self.settings = settings
        self.session = session
        self.pipeline = pipeline
        self.sinks = list(sinks)
        self.stats = Ros2Stats()
        self._sync = ApproximateSync(slop_ns=settings.slop_ns, queue_size=settings.queue_size,
                                     info_latest=settings.info_sync == "latest")
        self._cond = threading.Condition()
        self._arrival_ns: dict[int, int] = {}
        self._last_seq: dict[bytes, int] = {}
        self._outputs: list[_Output] = []
        self._declared: list[Any] = []
        self._worker: threading.Thread | None = None
        self._stop = False
        self._busy = False
        self._sequence = 0
        self._warned: set[str] = set()

    # ---------------------------------------------------------------- keys
    @property
    def style(self) -> KeyStyle:
        return self.settings.style

    def input_key(self, stream: Stream) -> str:
        """The key expression subscribed for ``stream`` (any type hash in rmw_zenoh style)."""
        s = self.settings
        topic = {Stream.COLOR: s.color_topic, Stream.DEPTH: s.depth_topic, Stream.INFO: s.info_topic}
        return subscription_key(topic[stream], _TYPES[stream], style=s.style, domain_id=s.domain_id,
                                namespace=s.namespace)

    def output_key(self, topic: str, msgtype: str) -> str:
        """The key detections of ``msgtype`` are put on for ``topic``."""
        s = self.settings
        return topic_key(topic, msgtype, style=s.style, domain_id=s.domain_id, namespace=s.namespace,
                         type_hash=cdr.type_hash(msgtype, s.distro))

    def _output_topics(self) -> list[tuple[str, str]]:
        s = self.settings
        return [(t, m) for t, m in ((s.detections_3d_topic, cdr.DETECTION_3D_ARRAY),
                                    (s.detections_2d_topic, cdr.DETECTION_2D_ARRAY)) if t]

    # ---------------------------------------------------------------- lifecycle
    def start(self) -> Ros2Bridge:
        s = self.settings
        cdr.typestore(s.distro)  # load the definitions now, not on the first frame
        zid = str(self.session.info.zid())
        for entity, (topic, msgtype) in enumerate(self._output_topics(), start=1):
            key = self.output_key(topic, msgtype)
            token = self._token_key(zid, entity, "MP", topic, msgtype)
            self._outputs.append(_Output(msgtype, topic, key, self.session.declare_publisher(key),
                                         gid_for(token)))
        for stream in Stream:
            self._declared.append(self.session.declare_subscriber(self.input_key(stream),
                                                                  self._callback(stream)))
        if s.style is KeyStyle.RMW_ZENOH and s.liveliness:
            self._declare_tokens(zid)
        self._stop = False
        self._worker = threading.Thread(target=self._work, name="rgbd-ros2", daemon=True)
        self._worker.start()
        log.info("ros2 (%s): %s + %s + %s -> %s", s.style.value,
                 *(self.input_key(st) for st in Stream), ", ".join(o.key for o in self._outputs))
        return self

    def stop(self) -> None:
        """Finish the frame in progress, then undeclare everything (the session stays open)."""
        with self._cond:
            self._stop = True
            self._cond.notify_all()
        if self._worker is not None:
            self._worker.join()
            self._worker = None
        for obj in reversed(self._declared):
            obj.undeclare()
        self._declared.clear()
        for out in self._outputs:
            out.publisher.undeclare()  # type: ignore[no-untyped-call]  # zenoh's stub is untyped
        self._outputs.clear()

    def __enter__(self) -> Ros2Bridge:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def _token_key(self, zid: str, entity: int, kind: str, topic: str, msgtype: str) -> str:
        s = self.settings
        return liveliness_key(domain_id=s.domain_id, zid=zid, node_id=_NODE_ID, entity_id=entity,
                              kind=kind, node_name=s.node_name, namespace=s.namespace,
                              topic=fully_qualified(topic, s.namespace), msgtype=msgtype,
                              type_hash=cdr.type_hash(msgtype, s.distro))

    def _declare_tokens(self, zid: str) -> None:
        """rmw_zenoh graph tokens: the node, its subscriptions and publishers."""
        s = self.settings
        lv = self.session.liveliness()
        keys = [liveliness_key(domain_id=s.domain_id, zid=zid, node_id=_NODE_ID, entity_id=0,
                               kind="NN", node_name=s.node_name, namespace=s.namespace)]
        keys += [self._token_key(zid, i, "MP", t, m)
                 for i, (t, m) in enumerate(self._output_topics(), start=1)]
        inputs = ((s.color_topic, cdr.IMAGE), (s.depth_topic, cdr.IMAGE), (s.info_topic, cdr.CAMERA_INFO))
        keys += [self._token_key(zid, i, "MS", t, m) for i, (t, m) in enumerate(inputs, start=len(keys))]
        self._declared += [lv.declare_token(k) for k in keys]

    # ---------------------------------------------------------------- status
    def status(self) -> dict[str, Any]:
        """Counters, keys and queue lengths (JSON-ready)."""
        with self._cond:
            st = self.stats
            return {"style": self.style.value, "source": self.settings.source,
                    "inputs": {x.value: self.input_key(x) for x in Stream},
                    "outputs": [o.key for o in self._outputs],
                    "received": dict(st.received), "lost": st.lost,
                    "bad_attachments": st.bad_attachments, "matched": st.matched,
                    "dropped": self._sync.dropped, "sync_resets": self._sync.resets,
                    "published": st.published, "rejected": st.rejected, "last_error": st.last_error,
                    "last_latency_ms": st.last_latency_ms,
                    "pending": {x.value: self._sync.pending(x) for x in Stream}}

    def idle(self) -> bool:
        """Nothing being processed and no complete set waiting."""
        with self._cond:
            return not self._busy and not self._sync.pending(Stream.COLOR)

    def wait_for_subscribers(self, timeout: float) -> bool:
        """Block until every output key has a matching subscriber (a ROS node listens), or
        ``timeout`` seconds pass; returns whether they all have one."""
        matched = threading.Event()
        outputs = list(self._outputs)

        def check(_: zenoh.MatchingStatus | None = None) -> None:
            if all(_has_subscriber(o.publisher) for o in outputs):
                matched.set()

        listeners = [o.publisher.declare_matching_listener(check) for o in outputs]
        try:
            check()
            return matched.wait(timeout)
        finally:
            for li in listeners:
                li.undeclare()  # type: ignore[no-untyped-call]

    # ---------------------------------------------------------------- zenoh callbacks (cheap)
    def _callback(self, stream: Stream) -> Callable[[zenoh.Sample], None]:
        def on_sample(sample: zenoh.Sample) -> None:
            self._on_sample(stream, sample)
        return on_sample

    def _on_sample(self, stream: Stream, sample: zenoh.Sample) -> None:
        now = time.time_ns()
        payload = sample.payload.to_bytes()
        try:
            stamp = cdr.peek_stamp_ns(payload)
        except FormatError as err:
            self._rejected(f"{stream.value} on {sample.key_expr}: {err}")
            return
        with self._cond:
            self.stats.received[stream.value] += 1
            if sample.attachment is not None:
                self._check_attachment(sample.attachment.to_bytes())
            self._sync.add(stream, Stamped(stamp, payload))
            if stream is Stream.COLOR:
                self._arrival_ns[stamp] = now
                while len(self._arrival_ns) > self.settings.queue_size:  # colors that never matched
                    del self._arrival_ns[next(iter(self._arrival_ns))]
            self._cond.notify()

    def _check_attachment(self, data: bytes) -> None:
        """Count messages lost between consecutive sequence numbers of a publisher."""
        try:
            att = Attachment.decode(data)
        except (FormatError, ValueError):
            self.stats.bad_attachments += 1
            return
        last = self._last_seq.get(att.source_gid)
        if last is not None and att.sequence_number > last + 1:
            self.stats.lost += att.sequence_number - last - 1
        self._last_seq[att.source_gid] = att.sequence_number

    # ---------------------------------------------------------------- worker
    def _work(self) -> None:
        while True:
            with self._cond:
                match = self._sync.pop()
                while match is None and not self._stop:
                    self._cond.wait()
                    match = self._sync.pop()
                if match is None:
                    return
                self._busy = True
                arrival = self._arrival_ns.pop(match.color.stamp_ns, time.time_ns())
                self._arrival_ns = {k: v for k, v in self._arrival_ns.items() if k > match.color.stamp_ns}
                self.stats.matched += 1
            try:
                self._process(match, arrival)
            except RgbdDetectError as err:
                self._rejected(str(err))
            except Exception as err:
                log.exception("ros2: internal error on a frame of %s", self.settings.source)
                self._rejected(f"internal: {err}")
            finally:
                with self._cond:
                    self._busy = False
                    self._cond.notify_all()

    def _frame(self, match: Matched) -> tuple[Frame, str]:
        """Decode a set into a Frame (and the color image's frame_id)."""
        distro = self.settings.distro
        color_msg = cdr.deserialize(match.color.payload, cdr.IMAGE, distro)
        depth_msg = cdr.deserialize(match.depth.payload, cdr.IMAGE, distro)
        info_msg = cdr.deserialize(match.info.payload, cdr.CAMERA_INFO, distro)
        color, order = cdr.color_from_image(color_msg)
        depth = cdr.depth_from_image(depth_msg)
        h, w = color.shape[:2]
        if depth.shape != (h, w):
            self._warn_once("resize", f"ros2: depth {depth.shape[1]}x{depth.shape[0]} resized to the "
                            f"color image's {w}x{h} (nearest neighbour); publish registered depth")
            depth = np.asarray(cv2.resize(depth, (w, h), interpolation=cv2.INTER_NEAREST), np.float32)
        intr = cdr.intrinsics_from_camera_info(info_msg, width=w, height=h)
        with self._cond:
            self._sequence += 1
            sequence = self._sequence
        frame = Frame(color, np.ascontiguousarray(depth, dtype=np.float32), intr, order,
                      match.color.stamp_ns, sequence, self.settings.source)
        return frame, str(color_msg.header.frame_id)

    def _process(self, match: Matched, arrival_ns: int) -> None:
        frame, frame_id = self._frame(match)
        det = self.pipeline(frame)
        distro = self.settings.distro
        stamp = match.color.stamp_ns
        for out in self._outputs:
            build = cdr.detection3d_array if out.msgtype == cdr.DETECTION_3D_ARRAY else cdr.detection2d_array
            payload = cdr.serialize(build(det, stamp_ns=stamp, frame_id=frame_id, distro=distro),
                                    out.msgtype, distro)
            out.sequence += 1
            if self.style is KeyStyle.RMW_ZENOH:
                att = Attachment(out.sequence, time.time_ns(), out.gid).encode()
                out.publisher.put(payload, attachment=att)
            else:
                out.publisher.put(payload)
        with self._cond:
            self.stats.published += 1
            self.stats.last_latency_ms = (time.time_ns() - arrival_ns) * _MS_PER_NS
        for sink in self.sinks:
            try:
                sink.write(det)
            except Exception:
                log.exception("ros2: sink %r failed", sink)

    def _rejected(self, message: str) -> None:
        with self._cond:
            self.stats.rejected += 1
            self.stats.last_error = message
        self._warn_once(message, f"ros2: rejected: {message}")

    def _warn_once(self, key: str, message: str) -> None:
        """Log each distinct problem once (a misconfigured camera would flood the log)."""
        with self._cond:
            if key in self._warned:
                return
            self._warned.add(key)
        log.warning("%s", message)


def _has_subscriber(publisher: zenoh.Publisher) -> bool:
    """Whether ``publisher`` has a matching subscriber.  ``matching_status`` is a
    MatchingStatus object at run time (always truthy), though the stub says bool."""
    status: Any = publisher.matching_status
    return bool(getattr(status, "matching", status))
