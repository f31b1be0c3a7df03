"""The Zenoh service: frames in on ``<prefix>/<source>/frame``, detections out.

Zenoh callbacks only admit the source, copy the payload into the scheduler's waiting frames
(newest wins per source, within a byte budget; what is dropped is counted) and wake a worker.
Workers decode, run the pipeline and publish, each source's frames in order (the rules are
:mod:`service.scheduler`'s).  ``<prefix>/detect`` queries wait in a bounded queue and are
answered by a worker.
"""

from __future__ import annotations

import logging
import threading
import time
from typing import Any

import zenoh

from segmentation.annotate import encode_jpeg
from segmentation.core.errors import RgbdDetectError, ValidationError
from segmentation.core.settings import to_mapping
from segmentation.frame import Frame
from service.detections import Detections
from service.memory_guard import MemoryGuard
from service.net.client import list_services
from service.net.config import ServiceSettings, open_zenoh_session
from service.net.intake_budget import ByteBudget
from service.net.messages import WIRE_KIND, detections_to_json, error_of, refusal_json, with_frame_id
from service.net.queries import FORGOTTEN, JOINING, NO_SOURCE, REFUSED, Query, QueryHandlers
from service.net.threadnice import TransportNice
from service.net.wire import WireLimits, check_message
from service.net.wireheader import WireError, check_size
from service.pending import Pending
from service.pictures import detection_picture
from service.pipeline import Pipeline, Prepared
from service.prepare_pool import PreparePool, WorkerError, decode_frame, pixel_work
from service.scheduler import QueryJob, Scheduler
from service.sinks import Sink
from service.sources import SourceRegistry, check_source, refusal_message
from service.stats import ServiceStats

__all__ = ["DetectionService", "Sink"]

log = logging.getLogger("rgbd_detect.service")


_MEMORY_CHECK_S = 0.05  # the resident set is read at most this often (a /proc read: ~20 us)
_FRAME_SUFFIX = "/frame"
_LOG_EVERY = 100  # a failure repeating every frame (a log, a junk source) is logged every 100th
_LOG_FIRST_REJECTS = 3  # ... after the first few rejected frames of a source
_PEERS_TIMEOUT_S = 0.3  # start waits this long for other instances' tokens; longer delays start

_Ready = tuple[Prepared, str, Pending]  # a prepared frame: its frame_id and how it arrived


class DetectionService(QueryHandlers):
    """Run with ``with DetectionService(settings) as svc: svc.wait()`` (or ``start``/``stop``).

    ``owns_process``: the service is the program (``serve``), so the process's resident
    memory is its own and ``settings.max_rss_mb`` bounds it; a service embedded in another
    program (a test, the demo) leaves that bound off, as the program's memory counts too.
    """

    def __init__(self, settings: ServiceSettings | None = None, *, pipeline: Pipeline | None = None,
                 session: zenoh.Session | None = None, sinks: list[Sink] | None = None,
                 limits: WireLimits | None = None, owns_process: bool = False) -> None:
        self.settings = settings or ServiceSettings()
        self.pipeline = pipeline or Pipeline(self.settings.pipeline)
        self.stats = ServiceStats(latency_window=self.settings.latency_window)
        self.sources = SourceRegistry(limit=self.settings.max_sources,
                                      idle_s=self.settings.source_idle_s)
        self.sinks = list(sinks or [])
        self.limits = limits or WireLimits()
        self._memory = MemoryGuard(limit_mb=self.settings.max_rss_mb if owns_process else 0,
                                   check_every_s=_MEMORY_CHECK_S)
        rate = self.settings.joining_mb_s * 2**20
        self._joining_budget = (ByteBudget(rate_bytes_s=rate, capacity=max(rate, self.limits.max_bytes))
                                if rate else None)
        self._session = session
        self._own_session = session is None
        self._cond = threading.Condition()
        self._scheduler: Scheduler[Query, _Ready] = Scheduler(
            budget_bytes=self.settings.max_pending_mb * 2**20, max_queries=self.settings.max_queries,
            prepares_per_source=max(self.settings.workers, self.settings.worker_processes))
        self._last: dict[str, Detections] = {}
        self._stop = False
        self._workers: list[threading.Thread] = []
        self._pool: PreparePool | None = None
        self._declared: list[Any] = []
        self._nice = TransportNice(self.settings.transport_nice if owns_process else 0)

    # ---------------------------------------------------------------- lifecycle
    @property
    def prefix(self) -> str:
        return self.settings.prefix

    @property
    def session(self) -> zenoh.Session:
        if self._session is None:
            raise RgbdDetectError("the service is not started")
        return self._session

    def start(self) -> DetectionService:
        if self._session is None:
            self._session = open_zenoh_session(self.settings.zenoh, max_message_bytes=self.limits.max_bytes)
        s, p, inst, src = self._session, self.prefix, self.settings.instance, self.settings.sources
        self._warn_if_shared(s)
        if self.settings.worker_processes and self._pool is None:  # before frames come in
            self._pool = PreparePool(self.settings.worker_processes, settings=self.pipeline.settings,
                                     limits=self.limits, keep_freed_mb=self.settings.keep_freed_mb)
        self._declared = [
            s.declare_subscriber(f"{p}/{src}/frame", self._on_frame),
            s.declare_queryable(f"{p}/detect", self._on_detect),
            s.declare_queryable(f"{p}/@service/{inst}/status", self._on_status),
            s.declare_queryable(f"{p}/{src}/objects", self._on_objects),
            s.liveliness().declare_token(f"{p}/@service/{inst}"),
        ]
        threads = self.settings.workers  # with processes, one more than them: a finish too
        if self.settings.worker_processes:
            threads = max(threads, self.settings.worker_processes + 1)
        for i in range(threads):
            t = threading.Thread(target=self._work, name=f"rgbd-worker-{i}", daemon=True)
            t.start()
            self._workers.append(t)
        self._nice.start()
        log.info("service %s on %s/%s (%d worker threads, %d worker processes)", inst, p, src,
                 threads, self.settings.worker_processes)
        return self

    def _warn_if_shared(self, session: zenoh.Session) -> None:
        """Other instances under this prefix answer our sources too unless theirs are disjoint."""
        if others := list_services(session, prefix=self.prefix, timeout=_PEERS_TIMEOUT_S):
            log.warning("other service instance(s) under %s: %s; each frame of a source that "
                        "their service.sources and ours (%s) both match is answered twice",
                        self.prefix, ", ".join(sorted(others)), self.settings.sources)

    def stop(self) -> None:
        """Finish the frames in flight, undeclare everything, close an owned session."""
        with self._cond:
            self._stop = True
            self._cond.notify_all()
        for t in self._workers:
            t.join()
        self._workers.clear()
        if self._pool is not None:
            self._pool.close()
            self._pool = None
        self._nice.stop()
        for obj in reversed(self._declared):
            obj.undeclare()
        self._declared.clear()
        with self._cond:
            left = self._scheduler.take_queries()
        for q, _, source, _ in left:
            self._refuse_query(q, refusal_json(
                source, "stopping", "the service is stopping; accepted: a query to a live instance"))
        if self._own_session and self._session is not None:
            self._session.close()  # type: ignore[no-untyped-call]
            self._session = None

    def __enter__(self) -> DetectionService:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def idle(self) -> bool:
        """No frame or query waiting or in progress."""
        with self._cond:
            return self._scheduler.idle()

    # ---------------------------------------------------------------- zenoh callbacks (cheap)
    def _source_of(self, key: str, suffix: str) -> str:
        return key[len(self.prefix) + 1: len(key) - len(suffix)]

    def _on_frame(self, sample: zenoh.Sample) -> None:
        source = self._source_of(str(sample.key_expr), _FRAME_SUFFIX)
        if not source:  # <prefix>/frame: no source chunk to answer on
            self.stats.rejected(NO_SOURCE, f"{sample.key_expr}: no <source> between prefix and /frame")
            return
        try:
            check_source(source)
        except ValidationError as err:  # counted; answered on its errors key (a valid key: it came as one)
            self.stats.rejected(NO_SOURCE, str(err))
            self.session.put(f"{self.prefix}/{source}/errors",
                             error_of(err, source=source, kind=WIRE_KIND))
            return
        joining = source not in self.sources  # admitted by its first valid frame, in a worker
        if joining and not self.sources.may_join(source):
            self.session.put(f"{self.prefix}/{source}/errors", self._refusal(source))
            return
        self.stats.received(JOINING if joining else source)
        if self._memory.over():  # before the copy: waiting frames are served, new ones refused
            self.stats.rejected(JOINING if joining else source, self._memory.message())
            self.session.put(f"{self.prefix}/{source}/errors", refusal_json(
                source, "limit", self._memory.message(), field="memory"))
            return
        size = len(sample.payload)
        try:
            check_size(size, self.limits)  # before the copy
        except WireError as err:
            self._reject(source, err, counted_as=JOINING if joining else source)
            return
        if joining and (refused := self._over_joining_budget(source, size)):
            n, body = refused
            self.session.put(f"{self.prefix}/{source}/errors", body)
            if _worth_logging(n, first=_LOG_FIRST_REJECTS):
                log.warning("refused frame %d of new sources unread: beyond service.joining_mb_s = "
                            "%d MB/s", n, self.settings.joining_mb_s)
            return
        payload = sample.payload.to_bytes()
        try:  # what the header decides, here: junk never waits for a worker (or holds one up)
            check_message(payload, limits=self.limits)
        except WireError as err:
            self._reject(source, err, counted_as=JOINING if joining else source)
            return
        now = time.time_ns()
        with self._cond:  # a newer frame replaces one not yet started; the budget keeps the newest
            for gone in self._scheduler.put_frame(source, Pending(payload, now, joining)):
                self.stats.dropped(gone if gone in self.sources else JOINING)
            self._cond.notify()

    def _admit(self, source: str) -> bool:
        """After a valid frame or query: whether ``source`` is served (if not, tell it
        :meth:`_refusal`); a displaced idle source's state is forgotten."""
        adm = self.sources.admit(source)
        if adm.evicted is not None:
            with self._cond:
                self._last.pop(adm.evicted, None)
            self.pipeline.forget(adm.evicted)
            if self._pool is not None:
                self._pool.forget(adm.evicted)
            self.stats.forget(adm.evicted, into=FORGOTTEN)
            log.info("source %s displaced %s (idle %.0f s or more)", source, adm.evicted,
                     self.sources.idle_s)
        return adm.admitted

    def _refusal(self, source: str) -> bytes:
        """Counted, and the error message a refused source gets."""
        message = refusal_message(source, self.sources)
        self.stats.rejected(REFUSED, message)
        return refusal_json(source, "limit", message, field="source")

    # ---------------------------------------------------------------- status
    def status(self) -> dict[str, Any]:
        with self._cond:
            waiting = self._scheduler.queries_waiting
        return {"version": 1, "id": self.settings.instance, "instance": self.settings.instance,
                "prefix": self.prefix,
                **self.stats.snapshot(), "queries_waiting": waiting,
                "model": self.pipeline.model_card,
                "config": to_mapping(self.settings)}

    # ---------------------------------------------------------------- workers
    # What runs next, and in which order each source's frames are prepared and finished, is
    # the scheduler's; here a worker runs the jobs it is given under the lock, and wakes
    # another worker when the scheduler says a job may be ready for it.
    def _work(self) -> None:
        while True:
            with self._cond:
                job = self._scheduler.next_job()
                while job is None and not self._stop:
                    self._cond.wait()
                    job = self._scheduler.next_job()
                if job is None:
                    return
            if isinstance(job, QueryJob):
                self._answer_query(*job.query)
            else:
                self._prepare_then_finish(job.source, job.frame, job.ticket)

    def _prepare_then_finish(self, source: str, pending: Pending, ticket: int) -> None:
        ready = None
        try:
            ready = self._prepare(source, pending)
        finally:
            with self._cond:
                ready, wake = self._scheduler.prepared(source, ready, ticket)
                if wake:
                    self._cond.notify()  # the next frame may be prepared meanwhile
        if ready is not None:
            self._finish_in_order(source, ready)

    def _finish_in_order(self, source: str, ready: _Ready) -> None:
        """Finish ``ready``, then each frame of ``source`` prepared meanwhile, in order."""
        item: _Ready | None = ready
        try:
            while item is not None:
                self._finish(source, *item)
                with self._cond:
                    item, wake = self._scheduler.finished(source)
                    if wake:  # no longer held back by the parked frame
                        self._cond.notify()
        finally:
            if item is not None:  # only when something escaped _finish (it catches Exception)
                with self._cond:
                    for _ in range(self._scheduler.abandon(source)):
                        self.stats.dropped(source)  # parked behind it: counted, not lost silently
                    self._cond.notify()

    def _decode(self, payload: bytes, source: str) -> tuple[Frame, str]:
        return decode_frame(payload, source=source, limits=self.limits,
                            radial=source in self.settings.radial_sources)

    def _prepare(self, source: str, pending: Pending) -> _Ready | None:
        counted_as = JOINING if pending.joining else source  # until the frame admits its source
        try:
            prepare = pixel_work(pending.payload, source=source, limits=self.limits,
                                 radial=source in self.settings.radial_sources,
                                 pipeline=self.pipeline, pool=self._pool)
            if not self._admit(source):
                self.session.put(f"{self.prefix}/{source}/errors", self._refusal(source))
                return None
            if pending.joining:
                self.stats.joined(source, came_from=JOINING)
            counted_as = source
            prepared, frame_id = prepare()
            return prepared, frame_id, pending
        except WorkerError as err:  # as the same error in this process would be answered
            if err.trace:
                log.error("internal error on a frame of %s (worker process):\n%s", source, err.trace)
            self._reject(source, err, kind=err.kind, counted_as=counted_as)
        except RgbdDetectError as err:
            self._reject(source, err, counted_as=counted_as)
        except Exception as err:
            log.exception("internal error on a frame of %s", source)
            self._reject(source, err, kind="internal", counted_as=counted_as)
        return None

    def _finish(self, source: str, prepared: Prepared, frame_id: str, pending: Pending) -> None:
        try:
            det = with_frame_id(self.pipeline.finish(prepared), frame_id)
        except RgbdDetectError as err:
            self._reject(source, err)
            return
        except Exception as err:
            log.exception("internal error on a frame of %s", source)
            self._reject(source, err, kind="internal")
            return
        frame = prepared.frame
        published = time.time_ns()
        body = detections_to_json(det, received_ns=pending.received_ns, published_ns=published)
        # counted before it is sent: a client that got the message sees it in status
        self.stats.answered(source, (published - pending.received_ns) / 1e6)
        self.session.put(f"{self.prefix}/{source}/detections", body)
        with self._cond:
            self._last[source] = det
        if self.settings.publish_annotated:
            self._publish_annotated(frame, det)
        for sink in self.sinks:  # spreadsheets, CSV, ...: a copy in memory, journalled in the background
            try:
                sink.write(det)
            except Exception as err:  # the detections went out; the log is told in status
                name = str(getattr(sink, "path", type(sink).__name__))
                n = self.stats.sink_failed(name, f"{type(err).__name__}: {err}")
                if _worth_logging(n, first=1):
                    log.error("log %s failed %d time(s), frames are not logged: %s", name, n, err,
                              exc_info=n == 1)

    def _reject(self, source: str, err: Exception, *, kind: str = "", counted_as: str = "") -> None:
        n = self.stats.rejected(counted_as or source, str(err))
        self.session.put(f"{self.prefix}/{source}/errors", error_of(err, source=source, kind=kind))
        if _worth_logging(n, first=_LOG_FIRST_REJECTS):  # a flood does not flood the log
            log.warning("rejected frame %d of %s: %s", n, source, err)

    def _publish_annotated(self, frame: Frame, det: Detections) -> None:
        img = detection_picture(frame.bgr(), det)
        q = self.settings.annotated_quality
        if (jpeg := encode_jpeg(img, quality=q)) is not None:
            self.session.put(f"{self.prefix}/{frame.source}/annotated", jpeg)


def _worth_logging(n: int, *, first: int) -> bool:
    """Log the ``first`` occurrences of a repeating failure, then every ``_LOG_EVERY``-th."""
    return n <= first or n % _LOG_EVERY == 0
