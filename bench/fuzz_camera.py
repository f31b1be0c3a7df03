"""The good camera of ``bench/fuzz.py``: a process of its own with a Zenoh session of its own.

A real camera beside a hostile peer is another device: its frames travel on its own link to
the service.  Published from the fuzzer's session instead, a 1.5 MB frame would queue behind
the fuzzer's 41 MB messages in that session's transmit queue (and, with Zenoh's default
``drop`` congestion control, be dropped there), so the figure would measure the fuzzer's own
link, not the service.  The camera publishes generated 640x480 frames at ``fps``, times each
answer on its detections key (sent to answered, one clock), tags it with whether the fuzz was
on when it was answered, and hands the figures back when told to stop.
"""

from __future__ import annotations

import multiprocessing as mp
import threading
import time
from dataclasses import dataclass, field
from multiprocessing.synchronize import Event

__all__ = ["CameraResult", "start_camera"]

GOOD = "good_cam"
FRAMES = 4  # distinct generated scenes cycled through


@dataclass
class CameraResult:
    """What the camera saw: frames sent, and (latency ms, during the fuzz) per answer."""

    sent: int = 0
    latency_ms: list[tuple[float, bool]] = field(default_factory=list)


def _run(endpoint: str, prefix: str, fps: float, fuzzing: Event, stop: Event, ready: Event,
         out: mp.Queue[CameraResult]) -> None:
    from segmentation.frame import Frame
    from segmentation.synthetic import SceneConfig, generate_scene
    from service.net.client import open_session
    from service.net.config import ZenohSettings
    from service.net.messages import detections_from_json
    from service.net.wire import encode_frame

    cfg = SceneConfig(width=640, height=480, n_objects=(4, 8))
    frames = [generate_scene(cfg, seed=300 + i)[0] for i in range(FRAMES)]
    result = CameraResult()
    sent_at: dict[int, int] = {}
    lock = threading.Lock()

    def on_detections(sample: object) -> None:
        now = time.perf_counter_ns()
        det, _ = detections_from_json(sample.payload.to_bytes())  # type: ignore[attr-defined]
        with lock:
            if (t0 := sent_at.get(det.sequence)) is not None:
                result.latency_ms.append(((now - t0) / 1e6, fuzzing.is_set()))

    with open_session(ZenohSettings(mode="peer", connect=(endpoint,), multicast=False)) as s:
        s.declare_subscriber(f"{prefix}/{GOOD}/detections", on_detections)
        ready.set()
        k = 0
        t0 = time.perf_counter()
        while not stop.is_set():
            f = frames[k % len(frames)]
            payload = encode_frame(Frame(f.color, f.depth, f.intrinsics, f.channel_order, k, k, GOOD))
            with lock:
                sent_at[k] = time.perf_counter_ns()
            s.put(f"{prefix}/{GOOD}/frame", payload)
            k += 1
            time.sleep(max(0.0, t0 + k / fps - time.perf_counter()))
        time.sleep(1.0)  # the last answers
        with lock:
            result.sent = k
            out.put(result)


@dataclass
class Camera:
    """A running camera process: set ``fuzzing`` while the fuzz runs, then :meth:`finish`."""

    process: mp.process.BaseProcess
    fuzzing: Event
    stop: Event
    out: mp.Queue[CameraResult]

    def finish(self, *, timeout: float = 60.0) -> CameraResult:
        self.stop.set()
        result = self.out.get(timeout=timeout)
        self.process.join(timeout=timeout)
        return result


def start_camera(endpoint: str, prefix: str, *, fps: float, timeout: float = 60.0) -> Camera:
    """Start the camera process (spawned: no Zenoh state inherited) and wait until it listens."""
    ctx = mp.get_context("spawn")
    fuzzing, stop, ready = ctx.Event(), ctx.Event(), ctx.Event()
    out: mp.Queue[CameraResult] = ctx.Queue()
    proc = ctx.Process(target=_run, args=(endpoint, prefix, fps, fuzzing, stop, ready, out),
                       name="fuzz-good-camera", daemon=True)
    proc.start()
    if not ready.wait(timeout):
        proc.kill()
        raise RuntimeError(f"the good camera process did not connect to {endpoint} in {timeout} s")
    return Camera(proc, fuzzing, stop, out)
