"""Worker processes for the pixel half of a frame: decode and ``Pipeline.prepare``.

With ``service.worker_processes = N`` the service's worker threads hand each frame's decode and
prepare (segment, measure, crops: ~80 % of a frame's time, a fair part of it holding the GIL)
to one of N ``spawn`` processes, so two frames' pixel work runs on two cores without the GIL
serialising it; ``finish`` (classify, track: per-source state) stays in the service, in frame
order, as with threads.

- **Hand-over** (:mod:`service.prepare_worker`, the processes' side).  Each process has two
  shared-memory blocks: the service copies the frame message into one, the process writes the
  decoded color and depth into the other and the service copies them out; only a small header
  and the rest of the prepared frame (regions without their label image, which ``finish`` does
  not read, measurements, crops) are pickled over the pipe.  bench/process_handoff.py: a
  640x480 round trip costs 0.67 ms (0.30 ms of the service's CPU) this way, 2.8 ms (0.85 ms)
  with the message as bytes over the pipe and the frame pickled back.
- **Per-source segmentation state** (:class:`~segmentation.segment.SourcePrior`: the
  previous frame's support plane and wall decision, ~230 bytes pickled) is kept here, in the
  service: it travels with each job and the new one comes back with the result, so any
  process can take any source's frame, and two frames of one source can be prepared at once
  (the service's scheduler allows one per process).  A frame starts from the newest prior
  kept when it starts: its predecessor's, as with threads, unless that one is still being
  prepared, then the one before (each frame checks the plane before reusing it, so an older
  prior costs at most a plane search).
- **Errors** come back as :class:`WorkerError` carrying the original's kind, field, sequence
  and message, and the stage that failed (decode or prepare), so the service answers them
  on the errors key as it does for its own.
- **A crashed process** (killed, out of memory) is noticed by its pipe closing: the frame is
  answered at once as an internal error (and counted as rejected), and the process is
  restarted in the background; the others keep taking jobs meanwhile.

Each process builds its own Pipeline once from the service's PipelineSettings (its model
file too, for the crop size); a Pipeline passed to the service with its own classifier is not
seen by the processes.
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import multiprocessing as mp
import pickle
import queue
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from multiprocessing.connection import Connection
from multiprocessing.process import BaseProcess
from multiprocessing.shared_memory import SharedMemory
from typing import cast

from segmentation.core.errors import RgbdDetectError
from segmentation.segment import SourcePrior
from service.net.wire import WireLimits
from service.pipeline import Pipeline, PipelineSettings, Prepared
from service.prepare_worker import (
    IMAGE_BYTES,
    Answer,
    Blocks,
    WorkerError,
    decode_frame,
    frame_from,
    serve,
    view,
)

__all__ = ["Done", "PreparePool", "WorkerError", "decode_frame", "pixel_work"]

log = logging.getLogger("rgbd_detect.service")

_READY_TIMEOUT_S = 120.0  # a process imports, loads the model and warms up within this
_POLL_S = 0.5  # a waiting thread checks this often that its process is still alive
_STOP_TIMEOUT_S = 10.0  # a stopping process exits within this, else it is terminated
_RETRY_S = 5.0  # a process that failed to restart is tried again after this


@dataclass(frozen=True, slots=True)
class Done:
    """A prepared frame from a worker process, its frame_id and the source's new prior."""

    prepared: Prepared
    frame_id: str
    prior: SourcePrior | None
    job: int = 0
    """The job's number: a prior is kept only over one of an earlier job (two frames of a
    source may be prepared at once and come back in either order)."""


class _Worker:
    """One worker process, the service's end of its pipe and its slot's shared memory."""

    def __init__(self, ctx: mp.context.SpawnContext, index: int, args: tuple[object, ...],
                 message: SharedMemory, images: SharedMemory) -> None:
        self.index = index
        self.message, self.images = message, images
        ours, theirs = ctx.Pipe(duplex=True)
        self.conn: Connection = ours
        self.process: BaseProcess = ctx.Process(
            target=serve, args=(theirs, *args, Blocks(message.name, images.name)),
            name=f"rgbd-prepare-{index}", daemon=True)
        self.process.start()
        theirs.close()  # only the process holds its end: its death closes the pipe

    def wait_ready(self, timeout: float) -> None:
        deadline = time.monotonic() + timeout
        while not self.conn.poll(_POLL_S):
            if not self.process.is_alive() or time.monotonic() > deadline:
                raise RgbdDetectError(f"worker process {self.index} did not start (exit code "
                                      f"{self.process.exitcode}); see its output above")
        try:
            ready = self.conn.recv()
        except (EOFError, OSError):
            ready = None
        if ready != "ready":
            raise RgbdDetectError(f"worker process {self.index} did not start (exit code "
                                  f"{self.process.exitcode}); see its output above")

    def run(self, payload: bytes, source: str, radial: bool, prior: SourcePrior | None) -> Done:
        """One job: ``payload`` into the message block, the answer (its images copied out of
        the images block); raises the worker's :class:`WorkerError`, or EOFError/OSError when
        the process died."""
        view(self.message)[:len(payload)] = payload
        self.conn.send_bytes(pickle.dumps((source, radial, prior, len(payload)),
                                          protocol=pickle.HIGHEST_PROTOCOL))
        while not self.conn.poll(_POLL_S):
            if not self.process.is_alive():
                raise EOFError
        answer = pickle.loads(self.conn.recv_bytes())
        if isinstance(answer, WorkerError):
            raise answer
        a = cast(Answer, answer)
        frame = frame_from(self.images, a.frame)
        return Done(Prepared(frame, a.regions, a.measurements, a.crops, a.timings_ms), a.frame_id,
                    a.prior)

    def close(self) -> None:
        with contextlib.suppress(OSError):  # already gone
            self.conn.send_bytes(b"")
        self.process.join(_STOP_TIMEOUT_S)
        if self.process.is_alive():
            self.process.terminate()
            self.process.join(_STOP_TIMEOUT_S)
        self.conn.close()


class PreparePool:
    """``processes`` worker processes preparing frames for the service's threads.

    Thread-safe: a thread calling :meth:`prepare` takes an idle process (waiting for one when
    all are busy) and gives it back when its frame is answered.
    """

    def __init__(self, processes: int, *, settings: PipelineSettings, limits: WireLimits,
                 keep_freed_mb: int = 0) -> None:
        if processes < 1:
            raise RgbdDetectError(f"PreparePool: got {processes} processes; accepted: >= 1")
        self._ctx = mp.get_context("spawn")
        self._args: tuple[object, ...] = (settings, limits, keep_freed_mb)
        self._priors: dict[str, tuple[int, SourcePrior | None]] = {}  # by the job that gave it
        self._jobs = 0
        self._restarting: list[threading.Thread] = []
        self._lock = threading.Lock()
        self._idle: queue.SimpleQueue[_Worker] = queue.SimpleQueue()
        self._all: list[_Worker] = []
        self._closed = False
        self.restarts = 0
        """Processes restarted after they died."""
        self._blocks = [(SharedMemory(create=True, size=limits.max_bytes),  # lazily backed:
                         SharedMemory(create=True, size=limits.max_pixels * IMAGE_BYTES))  # pages
                        for _ in range(processes)]  # are taken as frames that large arrive
        workers: list[_Worker] = []
        try:
            workers += [_Worker(self._ctx, i, self._args, *b) for i, b in enumerate(self._blocks)]
            for w in workers:
                w.wait_ready(_READY_TIMEOUT_S)
        except BaseException:
            for w in workers:
                w.process.kill()
                w.conn.close()
            self._unlink()
            raise
        for w in workers:
            self._all.append(w)
            self._idle.put(w)

    @property
    def pids(self) -> tuple[int | None, ...]:
        """The worker processes' ids (they change when one is restarted)."""
        with self._lock:
            return tuple(w.process.pid for w in self._all)

    def prepare(self, payload: bytes, *, source: str, radial: bool) -> Done:
        """Decode and prepare one frame message of ``source`` in a worker process; raises
        :class:`WorkerError` when that fails or the process dies (it is restarted in the
        background and takes jobs again once ready: the frame's answer does not wait)."""
        with self._lock:
            prior = self._priors.get(source, (0, None))[1]
            self._jobs += 1
            job = self._jobs
        worker = self._idle.get()
        try:
            done = worker.run(payload, source, radial, prior)
        except WorkerError:
            self._idle.put(worker)
            raise
        except (EOFError, OSError):
            worker.process.join(_STOP_TIMEOUT_S)  # dead or dying: its exit code
            code = worker.process.exitcode
            restart = threading.Thread(target=self._restart, args=(worker,),
                                       name="rgbd-prepare-restart", daemon=True)
            with self._lock:
                self._restarting = [t for t in self._restarting if t.is_alive()] + [restart]
            restart.start()
            raise WorkerError(f"the worker process preparing this frame died (exit code {code}); "
                              "it is restarted", stage="crash", kind="internal") from None
        self._idle.put(worker)
        return dataclasses.replace(done, job=job)

    def keep(self, source: str, done: Done) -> None:
        """``source``'s next frame starts from ``done``'s prior unless a later job's is kept
        (the service calls it once the frame that gave it was admitted)."""
        with self._lock:
            if done.job > self._priors.get(source, (0, None))[0]:
                self._priors[source] = done.job, done.prior

    def forget(self, source: str) -> None:
        """``source``'s next frame starts afresh (it was displaced)."""
        with self._lock:
            self._priors.pop(source, None)

    def _restart(self, dead: _Worker) -> None:
        """Replace ``dead`` (in a thread of its own); on failure it is tried again later."""
        dead.process.join(_STOP_TIMEOUT_S)
        dead.conn.close()
        log.error("worker process %d (pid %s) died with exit code %s; restarting it",
                  dead.index, dead.process.pid, dead.process.exitcode)
        if self._is_closed():
            return
        fresh = None
        try:
            fresh = _Worker(self._ctx, dead.index, self._args, dead.message, dead.images)
            fresh.wait_ready(_READY_TIMEOUT_S)
        except (RgbdDetectError, OSError) as err:
            log.error("worker process %d could not be restarted: %s", dead.index, err)
            if fresh is not None:
                fresh.process.kill()
                fresh.conn.close()
            time.sleep(_RETRY_S)
            self._idle.put(dead)  # its next job fails at once and restarts it again
            return
        with self._lock:
            closed = self._is_closed()
            if not closed:
                self._all[dead.index] = fresh
                self.restarts += 1
        if closed:
            fresh.close()
        else:
            self._idle.put(fresh)

    def _is_closed(self) -> bool:
        return self._closed

    def close(self) -> None:
        """Stop every process (after the service's threads stopped sending jobs)."""
        with self._lock:
            self._closed = True
            workers, self._all = list(self._all), []
            restarting = list(self._restarting)
        for t in restarting:  # a process being started stops once it is up
            t.join(_READY_TIMEOUT_S)
        for w in workers:
            w.close()
        self._unlink()

    def _unlink(self) -> None:
        for blocks in self._blocks:
            for b in blocks:
                b.close()
                b.unlink()
        self._blocks = []


Work = Callable[[], tuple[Prepared, str]]  # prepares a decoded frame: the Prepared, its frame_id


def pixel_work(payload: bytes, *, source: str, limits: WireLimits, radial: bool,
               pipeline: Pipeline, pool: PreparePool | None) -> Work:
    """Decode ``payload`` (raises when it is not a frame); returns what prepares it, to be called
    once the frame admitted its source.  With a ``pool`` both happen in one of its processes here
    and the returned call hands over the outcome: the Prepared, or the prepare's error."""
    if pool is None:
        frame, frame_id = decode_frame(payload, source=source, limits=limits, radial=radial)
        return lambda: (pipeline.prepare(frame), frame_id)
    try:
        done = pool.prepare(payload, source=source, radial=radial)
    except WorkerError as err:
        if err.stage != "prepare":  # undecodable, or the process died: not admitted
            raise
        failed = err  # decoded: admitted first, then rejected (as in the service's own threads)

        def fail() -> tuple[Prepared, str]:
            raise failed
        return fail

    def kept() -> tuple[Prepared, str]:
        pool.keep(source, done)
        return done.prepared, done.frame_id
    return kept
