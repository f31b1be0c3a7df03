"""The worker-process side of service.worker_processes (:mod:`service.prepare_pool`): decode a
frame message and run ``Pipeline.prepare`` on it, the message read from and the decoded images
written to the slot's shared memory, the rest of the answer pickled over the pipe.
"""

from __future__ import annotations

import dataclasses
import pickle
import traceback
from dataclasses import dataclass
from multiprocessing.connection import Connection
from multiprocessing.shared_memory import SharedMemory
from typing import Literal

import cv2
import numpy as np
from numpy.typing import NDArray

from segmentation.core.errors import RgbdDetectError
from segmentation.frame import ChannelOrder, Frame, Intrinsics
from segmentation.measure import Measurements
from segmentation.regions import Regions
from segmentation.registration import DepthModel, to_z_depth
from segmentation.segment import SourcePrior
from service.allocator import keep_freed_blocks
from service.net.wire import WireLimits, decode_message
from service.net.wireheader import WireError
from service.pipeline import Pipeline, PipelineSettings

__all__ = ["IMAGE_BYTES", "Answer", "Blocks", "Stage", "WorkerError", "decode_frame", "frame_from",
           "serve", "view"]

_CV_THREADS = 1  # OpenCV threads in a process: the processes are the parallelism (2 cost ~15 % more CPU)
IMAGE_BYTES = 3 + 4  # a decoded pixel: bgr8 color, float32 depth

Stage = Literal["decode", "prepare", "crash"]


class WorkerError(RgbdDetectError):
    """A frame's decode or prepare failed in a worker process (or the process died): the
    original error's kind, field, sequence and message, as the service answers them."""

    def __init__(self, message: str, *, stage: Stage, kind: str, field: str | None = None,
                 sequence: int | None = None, trace: str = "") -> None:
        super().__init__(message)
        self.message = message
        self.stage = stage
        self.kind = kind
        self.field = field
        self.sequence = sequence
        self.trace = trace
        """The worker's traceback of an unexpected error (empty for a project error)."""

    def __str__(self) -> str:
        return self.message

    def __reduce__(self) -> tuple[object, ...]:
        return _worker_error, (self.message, self.stage, self.kind, self.field, self.sequence,
                               self.trace)


def _worker_error(message: str, stage: Stage, kind: str, field: str | None, sequence: int | None,
                  trace: str) -> WorkerError:
    return WorkerError(message, stage=stage, kind=kind, field=field, sequence=sequence, trace=trace)


def decode_frame(payload: bytes, *, source: str, limits: WireLimits, radial: bool) -> tuple[Frame, str]:
    """The message's Frame (radial depth turned into z-depth when ``radial``) and frame_id."""
    frame, header = decode_message(payload, source=source, limits=limits)
    if radial:  # time-of-flight: radial distance -> z
        f = frame
        frame = Frame(f.color, to_z_depth(f.depth, f.intrinsics, DepthModel.RADIAL), f.intrinsics,
                      f.channel_order, f.timestamp_ns, f.sequence, f.source, f.pose)
    frame_id = header.get("frame_id")
    return frame, frame_id if isinstance(frame_id, str) else ""


def _error_kind(err: Exception) -> str:
    return "wire" if isinstance(err, WireError) else type(err).__name__


@dataclass(frozen=True, slots=True)
class Blocks:
    """A slot's two shared-memory blocks: the frame message in, the decoded images back."""

    message: str
    images: str


def view(block: SharedMemory) -> memoryview:
    if block.buf is None:  # closed
        raise RgbdDetectError(f"shared memory {block.name} is closed")
    return block.buf


def _images_to(block: SharedMemory, frame: Frame) -> None:
    """``frame``'s color and depth into ``block`` (color first, then depth)."""
    c = np.ndarray(frame.color.shape, np.uint8, buffer=block.buf)
    c[...] = frame.color
    d = np.ndarray(frame.depth.shape, np.float32, buffer=block.buf, offset=c.nbytes)
    d[...] = frame.depth
    del c, d  # no view may outlive the block's close


def frame_from(block: SharedMemory, like: _FrameInfo) -> Frame:
    """The Frame ``like`` describes, its images copied out of ``block``."""
    h, w = like.shape
    color = np.ndarray((h, w, 3), np.uint8, buffer=block.buf).copy()
    depth = np.ndarray((h, w), np.float32, buffer=block.buf, offset=color.nbytes).copy()
    return Frame(color, depth, like.intrinsics, like.channel_order, like.timestamp_ns,
                 like.sequence, like.source, like.pose)


@dataclass(frozen=True, slots=True)
class _FrameInfo:
    """A Frame without its images (they travel through shared memory)."""

    shape: tuple[int, int]
    intrinsics: Intrinsics
    channel_order: ChannelOrder
    timestamp_ns: int
    sequence: int
    source: str
    pose: NDArray[np.float64] | None

    @classmethod
    def of(cls, f: Frame) -> _FrameInfo:
        h, w = f.depth.shape
        return cls((h, w), f.intrinsics, f.channel_order, f.timestamp_ns, f.sequence, f.source, f.pose)


@dataclass(frozen=True, slots=True)
class Answer:
    """What a worker sends back for a prepared frame (the images are in its images block);
    the regions come without their label image (``finish`` reads their boxes)."""

    frame: _FrameInfo
    regions: Regions
    measurements: Measurements
    crops: NDArray[np.uint8]
    timings_ms: dict[str, float]
    frame_id: str
    prior: SourcePrior | None


# ------------------------------------------------------------------ in the worker process
def serve(conn: Connection, settings: PipelineSettings, limits: WireLimits, keep_freed_mb: int,
           blocks: Blocks) -> None:
    """A worker process: build the pipeline, then answer jobs until an empty one (or EOF)."""
    if keep_freed_mb:
        keep_freed_blocks(keep_freed_mb)
    cv2.setNumThreads(_CV_THREADS)
    pipeline = Pipeline(dataclasses.replace(settings, track=False))
    segmenter = pipeline.segmenter
    message, images = SharedMemory(name=blocks.message), SharedMemory(name=blocks.images)
    no_labels = np.zeros((0, 0), np.int32)
    conn.send("ready")
    try:
        while head := _recv(conn):
            source, radial, prior, n = pickle.loads(head)
            stage: Stage = "decode"
            try:
                payload = bytes(view(message)[:n])
                frame, frame_id = decode_frame(payload, source=source, limits=limits, radial=radial)
                stage = "prepare"
                segmenter.restore(source, prior)
                p = pipeline.prepare(frame)
                _images_to(images, p.frame)
                answer: object = Answer(_FrameInfo.of(p.frame), dataclasses.replace(
                    p.regions, labels=no_labels), p.measurements, p.crops, p.timings_ms, frame_id,
                    segmenter.prior(source))
            except Exception as err:  # noqa: BLE001 - every failure goes back as an answer
                project = isinstance(err, RgbdDetectError)
                answer = WorkerError(str(err), stage=stage,
                                     kind=_error_kind(err) if project else "internal",
                                     field=getattr(err, "field", None),
                                     sequence=getattr(err, "sequence", None),
                                     trace="" if project else traceback.format_exc())
            finally:
                segmenter.reset(source)  # the prior lives in the service between frames
            conn.send_bytes(pickle.dumps(answer, protocol=pickle.HIGHEST_PROTOCOL))
    finally:
        message.close()
        images.close()


def _recv(conn: Connection) -> bytes:
    """The next job's header; empty when the service stops (or its end of the pipe closed)."""
    try:
        return conn.recv_bytes()
    except EOFError:
        return b""
