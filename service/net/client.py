"""Client side of the protocol: publish frames, receive detections, query the service.

Used by the CLI tools (``replay``, ``watch``, ``status``, ``demo``) and the tests::

    with open_session(ZenohSettings(connect=("tcp/127.0.0.1:7447",), multicast=False)) as s:
        publish_frame(s, frame)
        dets = detect(s, frame)              # request/reply
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

import zenoh

from segmentation.core.errors import RgbdDetectError
from segmentation.frame import Frame
from service.detections import Detections
from service.net.config import SessionError, ZenohSettings, open_zenoh_session
from service.net.messages import detections_from_json, error_from_json
from service.net.wire import encode_frame

__all__ = ["PEER_TIMEOUT_S", "ServiceError", "detect", "list_services", "open_session",
           "publish_frame", "reached_session", "status", "subscribe_detections",
           "subscribe_errors", "wait_for_peer", "where"]

PEER_TIMEOUT_S = 3.0
"""Seconds ``replay``, ``watch`` and ``status`` wait for a first Zenoh peer or router before
failing; longer tolerates a slow network or a service still starting, shorter fails faster."""
PEER_POLL_S = 0.02
"""How often :func:`wait_for_peer` looks for a peer; shorter notices one sooner, costs wake-ups."""


class ServiceError(RgbdDetectError):
    """The service answered a request with an error, or did not answer."""


def open_session(settings: ZenohSettings | None = None) -> zenoh.Session:
    """A zenoh session (use it as a context manager so it is always closed); raises
    :class:`~service.net.config.SessionError` when zenoh cannot open it."""
    return open_zenoh_session(settings or ZenohSettings())


@contextmanager
def reached_session(settings: ZenohSettings, *,
                    timeout: float = PEER_TIMEOUT_S) -> Iterator[zenoh.Session]:
    """:func:`open_session`, then :func:`wait_for_peer`: a session known to reach someone."""
    with open_session(settings) as session:
        wait_for_peer(session, settings, timeout=timeout)
        yield session


def where(settings: ZenohSettings) -> str:
    """The endpoints ``settings`` reach out on, for messages: ``connect tcp/...``, ``listen
    tcp/...``, the config file, or multicast scouting."""
    parts = [f"{kind} {' '.join(eps)}" for kind, eps in (("connect", settings.connect),
                                                        ("listen", settings.listen)) if eps]
    if settings.config_file:
        parts.append(f"the endpoints of {settings.config_file}")
    if not parts:
        parts.append("multicast scouting" if settings.multicast else "no endpoint (multicast off)")
    return ", ".join(parts)


def wait_for_peer(session: zenoh.Session, settings: ZenohSettings, *,
                  timeout: float = PEER_TIMEOUT_S) -> None:
    """Return once ``session`` has a Zenoh peer or router; :class:`SessionError` naming the
    endpoints of ``settings`` after ``timeout`` seconds without one (a peer session opens
    even when nothing listens at its ``connect`` endpoints, and then reaches nobody)."""
    info = session.info
    if not wait_for(lambda: bool(info.peers_zid() or info.routers_zid()), timeout=timeout,
                    interval=PEER_POLL_S):
        raise SessionError(f"zenoh: nothing answered at {where(settings)} within {timeout:g} s "
                           "(no peer or router reached); is `rgbd-detect serve` or a zenoh "
                           "router running there? (--timeout waits longer)")


def publish_frame(session: zenoh.Session, frame: Frame, *, prefix: str = "rgbd",
                  **encoding: Any) -> int:
    """Publish ``frame`` on ``<prefix>/<frame.source>/frame``; returns the bytes sent.

    One frame as plain bytes; a camera's stream goes faster through
    :class:`~service.net.publisher.FramePublisher` (shared memory on one machine)."""
    payload = encode_frame(frame, **encoding)
    session.put(f"{prefix}/{frame.source}/frame", payload)
    return len(payload)


def subscribe_detections(session: zenoh.Session,
                         callback: Callable[[Detections, dict[str, Any]], None], *,
                         prefix: str = "rgbd", source: str = "**") -> zenoh.Subscriber[None]:
    """Call ``callback(detections, extras)`` for each detections message of ``source``
    (``**`` = every source).  Keep the returned subscriber; undeclare it when done."""
    def on_sample(sample: zenoh.Sample) -> None:
        det, extras = detections_from_json(sample.payload.to_bytes())
        callback(det, extras)

    return session.declare_subscriber(f"{prefix}/{source}/detections", on_sample)


def subscribe_errors(session: zenoh.Session, callback: Callable[[dict[str, Any]], None], *,
                     prefix: str = "rgbd", source: str = "**") -> zenoh.Subscriber[None]:
    """Call ``callback(error)`` for each rejected frame of ``source``."""
    return session.declare_subscriber(
        f"{prefix}/{source}/errors", lambda s: callback(error_from_json(s.payload.to_bytes())))


def detect(session: zenoh.Session, frame: Frame, *, prefix: str = "rgbd",
           timeout: float = 10.0, **encoding: Any) -> tuple[Detections, dict[str, Any]]:
    """Request/reply: send ``frame`` to ``<prefix>/detect`` and return the detections."""
    replies = session.get(f"{prefix}/detect?source={frame.source}", payload=encode_frame(frame, **encoding),
                          timeout=timeout)
    for reply in replies:
        if reply.ok is not None:
            det, extras = detections_from_json(reply.ok.payload.to_bytes())
            return det, extras
        if reply.err is not None:
            err = error_from_json(reply.err.payload.to_bytes())
            raise ServiceError(f"detect: {err.get('message', err)}")
    raise ServiceError(f"detect: no service answered on {prefix}/detect within {timeout} s")


def status(session: zenoh.Session, *, prefix: str = "rgbd", timeout: float = 3.0) -> list[dict[str, Any]]:
    """The status of every live service instance under ``prefix``."""
    out = []
    for reply in session.get(f"{prefix}/@service/*/status", timeout=timeout):
        if reply.ok is not None:
            out.append(json.loads(reply.ok.payload.to_bytes()))
    return sorted(out, key=lambda s: str(s.get("instance")))


def list_services(session: zenoh.Session, *, prefix: str = "rgbd", timeout: float = 3.0) -> list[str]:
    """Ids of the live service instances (from their liveliness tokens)."""
    ids = []
    for reply in session.liveliness().get(f"{prefix}/@service/*", timeout=timeout):
        if reply.ok is not None:
            ids.append(str(reply.ok.key_expr).rsplit("/", 1)[-1])
    return sorted(ids)


def wait_for(predicate: Callable[[], bool], *, timeout: float, interval: float = 0.01) -> bool:
    """Poll ``predicate`` until true or ``timeout`` seconds pass."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if predicate():
            return True
        time.sleep(interval)
    return predicate()
