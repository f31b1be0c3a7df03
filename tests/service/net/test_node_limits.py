"""What a hostile peer cannot do to a service: real Zenoh sessions on 127.0.0.1, multicast
off, the service in this process with a session of its own (as ``serve`` opens it) and a
client connected to it over tcp."""

from __future__ import annotations

import time
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import zenoh

from segmentation.frame import Frame, Intrinsics
from segmentation.synthetic import SceneConfig, generate_scene
from service.net.client import ServiceError, detect, open_session, publish_frame, subscribe_detections
from service.net.config import ZENOH_OVERHEAD_BYTES, ServiceSettings, ZenohSettings
from service.net.node import DetectionService
from service.net.wire import WireLimits, encode_frame
from service.pipeline import Pipeline, PipelineSettings
from tests.service.conftest import free_port
from tests.service.test_sources import Inbox

TOKEN_TIMEOUT_S = 30.0  # the client sees the service's liveliness token (declared last) within this


@dataclass
class Linked:
    """A service and a client session that reaches it."""

    svc: DetectionService
    client: zenoh.Session
    inbox: Inbox

    @property
    def prefix(self) -> str:
        return self.svc.prefix


def _wait_token(session: zenoh.Session, key: str) -> None:
    """Once the token is seen, the service's subscriber and queryables are known too."""
    for _ in range(int(TOKEN_TIMEOUT_S / 0.5)):
        if list(session.liveliness().get(key, timeout=0.5)):
            return
    raise AssertionError(f"no liveliness token {key}")


NO_SHM = "{ transport: { shared_memory: { enabled: false } } }"
"""A client on another machine: its large messages go over tcp (on one machine Zenoh hands
messages up to its shared-memory pool's size over as a reference, without reassembly)."""


@contextmanager
def linked_service(tmp_path: Path, *, limits: WireLimits | None = None,
                   pipeline: PipelineSettings | None = None, **kwargs: Any) -> Iterator[Linked]:
    """A service (``kwargs``: ServiceSettings keywords; without classification unless
    ``pipeline`` says) and a client linked to it."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    remote = tmp_path / "remote.json5"
    remote.write_text(NO_SHM)
    pipe = pipeline or PipelineSettings(classify=False)
    settings = ServiceSettings(prefix=f"lim{uuid.uuid4().hex[:6]}", instance="svc", pipeline=pipe,
                               zenoh=ZenohSettings(listen=(endpoint,), multicast=False), **kwargs)
    with DetectionService(settings, pipeline=Pipeline(pipe), limits=limits,
                          owns_process="max_rss_mb" in kwargs) as svc, \
            open_session(ZenohSettings(config_file=str(remote), mode="peer", connect=(endpoint,),
                                       multicast=False)) as client:
        inbox = Inbox()
        subs = [subscribe_detections(client, inbox.on_det, prefix=svc.prefix),
                client.declare_subscriber(f"{svc.prefix}/**/errors", inbox.on_error)]
        try:
            _wait_token(client, f"{svc.prefix}/@service/svc")
            yield Linked(svc, client, inbox)
        finally:
            for sub in subs:
                sub.undeclare()  # type: ignore[no-untyped-call]


@pytest.fixture
def linked(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[Linked]:
    """Parametrize indirectly with (ServiceSettings keywords, WireLimits) to change either."""
    kwargs, limits = getattr(request, "param", ({}, None))
    with linked_service(tmp_path, limits=limits, **kwargs) as link:
        yield link


def good_frame(source: str, sequence: int = 0) -> Frame:
    f = generate_scene(SceneConfig(n_objects=(2, 2)), seed=5)[0]
    return Frame(f.color, f.depth, f.intrinsics, f.channel_order, sequence, sequence, source)


def answered(inbox: Inbox, source: str, *, timeout: float = 30.0) -> bool:
    with inbox.cond:
        return inbox.cond.wait_for(lambda: any(d.source == source for d in inbox.dets), timeout)


def errors_of(inbox: Inbox, source: str, n: int = 1, *, timeout: float = 30.0) -> list[dict[str, object]]:
    with inbox.cond:
        inbox.cond.wait_for(lambda: sum(e["source"] == source for e in inbox.errors) >= n, timeout)
        return [e for e in inbox.errors if e["source"] == source]


# ---------------------------------------------------------------- problem 3: tall frames


def test_a_tall_frame_is_refused_on_its_errors_key_and_a_good_camera_is_served(linked: Linked) -> None:
    w, h = 1, 8_294_400  # within max_pixels and max_bytes: 41 MB raw
    tall = Frame(np.zeros((h, w, 3), np.uint8), np.ones((h, w), np.float32),
                 Intrinsics(500.0, 500.0, 0.5, h / 2, w, h), sequence=3, source="tall")
    linked.client.put(f"{linked.prefix}/tall/frame", encode_frame(tall),
                      congestion_control=zenoh.CongestionControl.BLOCK)  # 41 MB: no fragment dropped
    (err,) = errors_of(linked.inbox, "tall")
    assert (err["kind"], err["field"], err["sequence"]) == ("wire", "color.height", 3)
    assert err["message"] == ("color.height: got 1x8294400 (aspect 8.294e+06:1); accepted: a longer side "
                              "at most max_aspect = 4 times the shorter (WireLimits)")
    publish_frame(linked.client, good_frame("cam"), prefix=linked.prefix)
    assert answered(linked.inbox, "cam")
    counts = linked.svc.status()["sources"]
    assert counts["cam"]["frames_out"] == 1
    assert (counts["(new sources)"]["rejected"], counts["(new sources)"]["frames_out"]) == (1, 0)
    assert "tall" not in counts  # never admitted: no slot, no counters of its own


# ---------------------------------------------------------------- problem 5: oversize messages

MAX_BYTES = 1_000_000


@pytest.mark.parametrize("linked", [({}, WireLimits(max_bytes=MAX_BYTES))], indirect=True)
def test_zenoh_drops_a_message_beyond_max_bytes_and_the_service_keeps_serving(linked: Linked) -> None:
    put = linked.client.put
    block = zenoh.CongestionControl.BLOCK  # nothing dropped on the way out
    put(f"{linked.prefix}/huge/frame", bytes(MAX_BYTES + ZENOH_OVERHEAD_BYTES + 1), congestion_control=block)
    put(f"{linked.prefix}/huger/frame", bytes(20 * MAX_BYTES), congestion_control=block)
    put(f"{linked.prefix}/over/frame", bytes(MAX_BYTES + 1), congestion_control=block)  # within the slack
    good = good_frame("cam")
    assert len(encode_frame(good)) > MAX_BYTES  # raw: 1.5 MB, dropped by the transport too
    publish_frame(linked.client, good, prefix=linked.prefix)
    publish_frame(linked.client, good, prefix=linked.prefix, color_encoding="jpeg", depth_encoding="png16")
    assert answered(linked.inbox, "cam")  # on one link, in order: the messages before it came or never will
    (err,) = errors_of(linked.inbox, "over")  # what passes Zenoh's limit is refused by the service's
    assert err["message"] == (f"payload: got {MAX_BYTES + 1} bytes; accepted: at most max_bytes = "
                              f"{MAX_BYTES} (WireLimits)")
    counts = linked.svc.status()["sources"]
    assert sorted(counts) == ["(new sources)", "cam"]
    assert (counts["cam"]["frames_in"], counts["cam"]["frames_out"]) == (1, 1)
    # only over reached the service (huge, huger and the raw frame did not), refused by max_bytes
    assert (counts["(new sources)"]["frames_in"], counts["(new sources)"]["rejected"]) == (1, 1)


# ---------------------------------------------------------------- problem 4: slot exhaustion

JUNK_KEYS = 100
SERVED_AT_ONCE_S = 10.0  # a shared 2-core machine; measured well under 1 s


@pytest.mark.parametrize("linked", [({"max_sources": 4}, None)], indirect=True)
def test_junk_on_many_keys_takes_no_slot_and_a_new_camera_is_served_at_once(linked: Linked) -> None:
    header_only = encode_frame(good_frame("x"))[:400]  # a valid start, truncated
    for i in range(JUNK_KEYS):
        linked.client.put(f"{linked.prefix}/junk{i}/frame", b"\x00garbage" if i % 2 else header_only)
    t0 = time.monotonic()
    publish_frame(linked.client, good_frame("cam"), prefix=linked.prefix)
    assert answered(linked.inbox, "cam", timeout=SERVED_AT_ONCE_S), time.monotonic() - t0
    with linked.inbox.cond:
        assert linked.inbox.cond.wait_for(lambda: len(linked.inbox.errors) >= JUNK_KEYS, timeout=30)
        errors = list(linked.inbox.errors)
    assert {e["kind"] for e in errors} == {"wire"}  # each junk key answered, none refused as "limit"
    assert sorted({e["source"] for e in errors}) == sorted(f"junk{i}" for i in range(JUNK_KEYS))
    assert "cam" in linked.svc.sources and len(linked.svc.sources) == 1
    counts = linked.svc.status()["sources"]
    assert sorted(counts) == ["(new sources)", "cam"]
    assert (counts["(new sources)"]["frames_in"], counts["(new sources)"]["rejected"]) == (JUNK_KEYS,) * 2


# ---------------------------------------------------------------- new sources' byte budget

FRAME_BYTES = len(encode_frame(good_frame("cam")))  # a 640x480 frame: ~1.5 MB


@pytest.mark.parametrize("linked", [({"joining_mb_s": 1}, WireLimits(max_bytes=FRAME_BYTES + 400_000))],
                         indirect=True)
def test_new_sources_beyond_their_budget_are_refused_unread_and_admitted_ones_never(linked: Linked) -> None:
    """joining_mb_s = 1: the bucket holds one frame (capacity max_bytes); the first new
    source's frame spends it, a second new source's right behind it is refused unread with a
    limit error naming joining; the first source, admitted by its valid frame, is served on."""
    publish_frame(linked.client, good_frame("cam"), prefix=linked.prefix)
    publish_frame(linked.client, good_frame("late"), prefix=linked.prefix)
    (err,) = errors_of(linked.inbox, "late")
    assert (err["kind"], err["field"]) == ("limit", "joining")
    assert str(err["message"]).startswith("joining: got a 1.5 MB frame of a source not admitted yet")
    assert "service.joining_mb_s = 1 MB/s" in str(err["message"])
    assert answered(linked.inbox, "cam")
    for k in range(1, 4):  # an admitted source does not draw on the budget
        publish_frame(linked.client, good_frame("cam", k), prefix=linked.prefix)
    with linked.inbox.cond:
        assert linked.inbox.cond.wait_for(
            lambda: sum(d.source == "cam" for d in linked.inbox.dets) == 4, timeout=30)
    counts = linked.svc.status()["sources"]
    assert counts["(new sources)"]["rejected"] == 1 and "late" not in counts
    assert not [e for e in linked.inbox.errors if e["source"] == "cam"]


@pytest.mark.parametrize("linked", [({"joining_mb_s": 1}, WireLimits(max_bytes=FRAME_BYTES + 400_000))],
                         indirect=True)
def test_a_new_source_s_query_beyond_the_budget_is_refused_unread(linked: Linked) -> None:
    """The same budget covers detect queries of sources not admitted yet."""
    publish_frame(linked.client, good_frame("cam"), prefix=linked.prefix)  # spends the bucket
    with pytest.raises(ServiceError, match=r"detect: joining: got a 1.5 MB frame of a source not "
                                           r"admitted yet .* service.joining_mb_s = 1 MB/s"):
        detect(linked.client, good_frame("late"), prefix=linked.prefix, timeout=30)
    assert answered(linked.inbox, "cam")
    det, _ = detect(linked.client, good_frame("cam", 1), prefix=linked.prefix, timeout=30)
    assert det.source == "cam"  # admitted: its queries are not limited


# ---------------------------------------------------------------- problem 6: a memory bound


@pytest.mark.parametrize("linked", [({"max_rss_mb": 1}, None)], indirect=True)
def test_over_max_rss_new_frames_are_refused_naming_memory(linked: Linked) -> None:
    """A service whose resident set is over max_rss_mb (1 MB: always) refuses new frames on
    their errors key with a limit error naming memory, counts them, and keeps serving queries
    of its status."""
    publish_frame(linked.client, good_frame("cam", 4), prefix=linked.prefix)
    (err,) = errors_of(linked.inbox, "cam")
    assert (err["kind"], err["field"]) == ("limit", "memory")
    assert str(err["message"]).startswith("memory: got a resident set of ")
    assert "accepted: at most service.max_rss_mb = 1 MB" in str(err["message"])
    assert not linked.inbox.dets
    counts = linked.svc.status()["sources"]
    assert counts["(new sources)"]["rejected"] == 1 and "cam" not in counts
