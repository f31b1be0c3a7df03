"""The service's queryables: ``<prefix>/detect`` (a frame in the query, detections in the
reply), ``<prefix>/@service/<id>/status`` and ``<prefix>/<source>/objects``.

A mixin of :class:`service.net.node.DetectionService`: a ``detect`` query is checked in the
Zenoh callback (source name, slot, size), waits in the scheduler's bounded query queue and is
answered by a worker (:meth:`QueryHandlers._answer_query`).
"""

from __future__ import annotations

import json
import threading
import time
from typing import TYPE_CHECKING, Any

import zenoh

from segmentation.core.errors import ValidationError
from segmentation.frame import Frame
from service.detections import Detections
from service.net.intake_budget import ByteBudget, joining_refusal
from service.net.messages import WIRE_KIND, detections_to_json, error_of, refusal_json, with_frame_id
from service.net.wire import WireLimits
from service.net.wireheader import WireError, check_size
from service.sources import SourceRegistry, check_source
from service.stats import ServiceStats

if TYPE_CHECKING:
    from service.net.config import ServiceSettings
    from service.pipeline import Pipeline
    from service.scheduler import Scheduler

__all__ = ["FORGOTTEN", "JOINING", "NO_SOURCE", "REFUSED", "Query", "QueryHandlers"]

NO_SOURCE = "(no source)"  # status bucket of frames on <prefix>/frame or a forbidden source name
REFUSED = "(over max_sources)"  # status bucket of frames and queries of refused sources
FORGOTTEN = "(forgotten sources)"  # status bucket of the counts of displaced idle sources
JOINING = "(new sources)"  # status bucket of frames and queries of sources not admitted yet

Query = tuple[zenoh.Query, bytes, str, int]  # a waiting query: it, its payload, source, received ns


class QueryHandlers:
    """The queryables of a :class:`~service.net.node.DetectionService` (which provides the
    attributes and methods declared here)."""

    settings: ServiceSettings
    pipeline: Pipeline
    stats: ServiceStats
    sources: SourceRegistry
    limits: WireLimits
    _cond: threading.Condition
    _scheduler: Scheduler[Query, Any]
    _last: dict[str, Detections]
    _joining_budget: ByteBudget | None

    if TYPE_CHECKING:
        @property
        def prefix(self) -> str: ...

        def status(self) -> dict[str, Any]: ...

        def _refusal(self, source: str) -> bytes: ...

        def _admit(self, source: str) -> bool: ...

        def _decode(self, payload: bytes, source: str) -> tuple[Frame, str]: ...

    def _on_detect(self, query: zenoh.Query) -> None:
        source = query.parameters.get("source")
        source = "query" if source is None else source
        try:
            check_source(source)
        except ValidationError as err:  # refused before it takes a source slot
            self.stats.rejected(NO_SOURCE, str(err))
            self._refuse_query(query, error_of(err, source=source, kind=WIRE_KIND))
            return
        if not self.sources.may_join(source):  # admitted by its first valid frame, in a worker
            self._refuse_query(query, self._refusal(source))
            return
        size = len(query.payload) if query.payload is not None else 0
        try:
            check_size(size, self.limits)
        except WireError as err:
            self._refuse_query(query, error_of(err, source=source))
            return
        if source not in self.sources and (refused := self._over_joining_budget(source, size)):
            self._refuse_query(query, refused[1])
            return
        payload = query.payload.to_bytes() if query.payload is not None else b""
        with self._cond:
            busy = not self._scheduler.put_query((query, payload, source, time.time_ns()))
            if not busy:
                self._cond.notify()
        if busy:
            n = self.settings.max_queries
            self._refuse_query(query, refusal_json(
                source, "busy", f"queries: got one more while {n} wait; accepted: at most {n} "
                "waiting (service.max_queries); retry, or publish frames instead (newest wins)"))

    def _over_joining_budget(self, source: str, size: int) -> tuple[int, bytes] | None:
        """For a frame or query of a source not admitted yet: None while ``size`` bytes fit in
        ``service.joining_mb_s``; beyond it, counted as rejected (its count among new sources'
        rejections, and the ``limit`` error body to answer with), its bytes never copied."""
        if self._joining_budget is None or self._joining_budget.take(size):
            return None
        message = joining_refusal(size, self.settings.joining_mb_s)
        n = self.stats.rejected(JOINING, message)
        return n, refusal_json(source, "limit", message, field="joining")

    def _refuse_query(self, query: zenoh.Query, body: bytes) -> None:
        """Answer ``query`` at once with the error ``body`` (counted) and release it."""
        self.stats.query(ok=False)
        try:
            query.reply_err(body)
        finally:
            query.drop()  # type: ignore[no-untyped-call]  # zenoh's stub is untyped

    def _on_status(self, query: zenoh.Query) -> None:
        query.reply(query.key_expr, json.dumps(self.status(), default=str, allow_nan=False).encode())

    def _on_objects(self, query: zenoh.Query) -> None:
        key = str(query.key_expr)
        with self._cond:
            last = dict(self._last)
        for source, det in last.items():
            k = f"{self.prefix}/{source}/objects"
            if zenoh.KeyExpr(k).intersects(zenoh.KeyExpr(key)):
                query.reply(k, detections_to_json(det, received_ns=0, published_ns=time.time_ns()))

    def _answer_query(self, query: zenoh.Query, payload: bytes, source: str, received: int) -> None:
        counted_as = source if source in self.sources else JOINING  # until it admits its source
        try:
            frame, frame_id = self._decode(payload, source)
            if not self._admit(source):
                self._refuse_query(query, self._refusal(source))
                return
            counted_as = source
            det = with_frame_id(self.pipeline(frame), frame_id)
        except Exception as err:  # noqa: BLE001 - answered as an error reply, never raised
            self.stats.rejected(counted_as, str(err))
            self._refuse_query(query, error_of(err, source=source))
            return
        try:
            self.stats.query(ok=True)
            query.reply(f"{self.prefix}/detect",
                        detections_to_json(det, received_ns=received, published_ns=time.time_ns()))
        finally:
            query.drop()  # type: ignore[no-untyped-call]
