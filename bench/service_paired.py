"""The paired half of bench/service.py: frames over Zenoh and the same frames in-process,
alternating one by one, so the shared machine's drift falls on both halves alike (the
method is in bench/service.py's docstring)."""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass

import numpy as np

from segmentation.frame import DepthUnit, Frame
from service.net.messages import detections_from_json
from service.net.publisher import FramePublisher
from service.net.wire import encode_frame_parts
from service.pipeline import Pipeline

__all__ = ["Camera", "Paired", "camera_arrays", "hot_ms", "in_process_once", "run_paired"]

PREFIX = "bench"  # bench/service.py's key prefix
PAIR_TIMEOUT_S = 1.0  # a paired frame's reply waited for this long, then counted missing
BOOTSTRAP = 2000  # resamples for the overhead's interval: more is steadier, and slower


def pause_until(t: float) -> None:
    """Sleep until ``time.perf_counter()`` reaches ``t`` (at once if it has)."""
    if (left := t - time.perf_counter()) > 0:
        time.sleep(left)


Camera = list[tuple[Frame, np.ndarray]]  # each scene with the uint16 mm depth a driver hands over


def camera_arrays(frames: list[Frame]) -> Camera:
    """Each frame with the uint16 millimetre depth a camera driver hands over for it: the very
    values the client puts on the wire (16UC1, scale 0.001)."""
    return [(f, np.frombuffer(encode_frame_parts(f)[2], "<u2").reshape(f.shape).copy())
            for f in frames]


def in_process_once(pipeline: Pipeline, f: Frame, depth_mm: np.ndarray, k: int) -> tuple[float, float]:
    """Build frame ``k`` from the camera's arrays and run ``pipeline`` on it: the time (ms) of
    both, and of the pipeline call alone."""
    t = time.perf_counter()
    frame = Frame.from_raw(f.color, depth_mm, f.intrinsics, depth_unit=DepthUnit.MM,
                           channel_order=f.channel_order, timestamp_ns=k, sequence=k,
                           source=f.source)
    t1 = time.perf_counter()
    pipeline(frame)
    t2 = time.perf_counter()
    return (t2 - t) * 1000, (t2 - t1) * 1000


def hot_ms(pipeline: Pipeline, raw: Camera, *, k0: int, n: int) -> list[float]:
    """:func:`in_process_once` back to back on frames ``k0 .. k0 + n - 1`` cycled from
    ``raw`` (numbered so the tracker sees one growing sequence): caches stay hot."""
    return [in_process_once(pipeline, *raw[k % len(raw)], k)[0] for k in range(k0, k0 + n)]


@dataclass(frozen=True)
class Paired:
    """Frames over Zenoh and in-process, alternating one by one (ms; NaN: no reply)."""

    zenoh_ms: np.ndarray
    in_process_ms: np.ndarray
    pipeline_ms: np.ndarray

    def overhead(self, of: np.ndarray | None = None) -> float:
        """Median latency over Zenoh / median in-process time, over all pairs or pairs ``of``."""
        of = np.arange(len(self.zenoh_ms)) if of is None else of
        return float(np.nanmedian(self.zenoh_ms[of]) / np.median(self.in_process_ms[of]))

    def interval(self, *, resamples: int = BOOTSTRAP, seed: int = 0) -> tuple[float, float]:
        """95 % bootstrap interval of :meth:`overhead`, resampling pairs."""
        rng = np.random.default_rng(seed)
        n = len(self.zenoh_ms)
        ratios = [self.overhead(rng.integers(0, n, n)) for _ in range(resamples)]
        lo, hi = np.percentile(ratios, [2.5, 97.5])
        return float(lo), float(hi)


def run_paired(publisher: FramePublisher, pipeline: Pipeline, source: str, raw: Camera,
               fps: float, *, k0: int, n: int) -> Paired:
    """``n`` pairs, one frame a slot of ``1 / fps``: a frame over Zenoh and its reply waited
    for, then the same scene in-process.  A slow or fast spell of this shared machine, which
    drifts from one second to the next, falls on both halves of a pair alike, and both sides
    idle the same two slots between their frames, so they wake equally cold."""
    arrived: dict[int, int] = {}
    got = threading.Event()

    def on_sample(sample: object) -> None:
        now = time.perf_counter_ns()
        det, _ = detections_from_json(sample.payload.to_bytes())  # type: ignore[attr-defined]
        arrived[det.sequence] = now
        got.set()

    zen, inp, pipe = np.full(n, np.nan), np.zeros(n), np.zeros(n)
    sub = publisher.session.declare_subscriber(f"{PREFIX}/{source}/detections", on_sample)
    try:
        t0 = time.perf_counter()
        for i in range(n):
            k = k0 + 2 * i
            f, depth_mm = raw[i % len(raw)]
            message = publisher.encode(Frame(f.color, f.depth, f.intrinsics, f.channel_order,
                                             k, k, source))
            pause_until(t0 + 2 * i / fps)
            got.clear()
            sent = time.perf_counter_ns()
            publisher.send(message)
            deadline = time.perf_counter() + PAIR_TIMEOUT_S
            while k not in arrived and (left := deadline - time.perf_counter()) > 0:
                got.wait(left)
                got.clear()
            if k in arrived:
                zen[i] = (arrived[k] - sent) / 1e6
            pause_until(t0 + (2 * i + 1) / fps)
            inp[i], pipe[i] = in_process_once(pipeline, f, depth_mm, k + 1)  # the same scene
    finally:
        sub.undeclare()  # type: ignore[no-untyped-call]
    return Paired(zen, inp, pipe)


