"""The good camera of ``bench/fuzz.py``: a process of its own with a Zenoh session of its own.

A real camera beside a hostile peer is another device: its frames travel on its own link to
the service.  Published from the fuzzer's session instead, a 1.5 MB frame would queue behind
the fuzzer's 41 MB messages in that session's transmit queue (and, with Zenoh's default
``drop`` congestion control, be dropped there), so the figure would measure the fuzzer's own
link, not the service.  The camera publishes generated 640x480 frames at ``fps``, times each
answer on its detections key (sent to answered, one clock), tags it with the fuzzer's phase
(:data:`FIRST`, :data:`QUIET`, :data:`FUZZ`, :data:`GAP`) when the frame was sent and when it was answered,
and hands the figures back when told to stop.
"""

from __future__ import annotations

import multiprocessing as mp
import queue
import threading
import time
from dataclasses import dataclass, field
from multiprocessing.sharedctypes import Synchronized
from multiprocessing.synchronize import Event

__all__ = ["FIRST", "FUZZ", "GAP", "QUIET", "CameraResult", "start_camera"]

#: the fuzzer's phases: silent windows between its sending windows, sending, silent while the
#: junk still queued is answered, and the silent phase before the first window
QUIET, FUZZ, GAP, FIRST = 0, 1, 2, 3

GOOD = "good_cam"
FRAMES = 4  # distinct generated scenes cycled through
ROUTE_TIMEOUT_S = 30.0  # the camera's new session sees the service's token within this
LAST_ANSWERS_S = 5.0  # after the last frame, answers still waited for this long


@dataclass
class CameraResult:
    """What the camera saw: frames sent, and (latency ms, phase at sending, phase at the
    answer) per answer."""

    sent: int = 0
    latency_ms: list[tuple[float, int, int]] = field(default_factory=list)

    def of(self, phase: int, *, skip: int = 0) -> list[float]:
        """Latencies of the frames sent and answered in ``phase``, the first ``skip`` answers
        of all left out (warm-up)."""
        return [ms for ms, sent, got in self.latency_ms[skip:] if sent == got == phase]


def _run(endpoint: str, prefix: str, fps: float, phase: Synchronized[int], stop: Event,
         ready: Event, out: mp.Queue[CameraResult]) -> None:
    from segmentation.frame import Frame
    from segmentation.synthetic import SceneConfig, generate_scene
    from service.net.client import list_services, open_session
    from service.net.config import ZenohSettings
    from service.net.messages import detections_from_json
    from service.net.wire import encode_frame

    cfg = SceneConfig(width=640, height=480, n_objects=(4, 8))
    frames = [generate_scene(cfg, seed=300 + i)[0] for i in range(FRAMES)]
    result = CameraResult()
    sent_at: dict[int, tuple[int, int]] = {}  # sequence -> (ns, phase)
    lock = threading.Lock()

    def on_detections(sample: object) -> None:
        now = time.perf_counter_ns()
        det, _ = detections_from_json(sample.payload.to_bytes())  # type: ignore[attr-defined]
        with lock:
            if (sent := sent_at.get(det.sequence)) is not None:
                result.latency_ms.append(((now - sent[0]) / 1e6, sent[1], int(phase.value)))

    with open_session(ZenohSettings(mode="peer", connect=(endpoint,), multicast=False)) as s:
        s.declare_subscriber(f"{prefix}/{GOOD}/detections", on_detections)
        deadline = time.monotonic() + ROUTE_TIMEOUT_S
        while not list_services(s, prefix=prefix, timeout=0.5):  # its route to the service is up
            if time.monotonic() > deadline:
                return  # never ready: start_camera reports it
        ready.set()
        k = 0
        t0 = time.perf_counter()
        while not stop.is_set():
            f = frames[k % len(frames)]
            payload = encode_frame(Frame(f.color, f.depth, f.intrinsics, f.channel_order, k, k, GOOD))
            with lock:
                sent_at[k] = (time.perf_counter_ns(), int(phase.value))
            s.put(f"{prefix}/{GOOD}/frame", payload)
            k += 1
            time.sleep(max(0.0, t0 + k / fps - time.perf_counter()))
        deadline = time.monotonic() + LAST_ANSWERS_S
        while time.monotonic() < deadline:  # the last answers (a loaded machine: seconds)
            with lock:
                if len(result.latency_ms) >= k:
                    break
            time.sleep(0.05)
        with lock:
            result.sent = k
            out.put(result)


@dataclass
class Camera:
    """A running camera process: tell it the fuzzer's phase (:meth:`set_phase`), then
    :meth:`finish`."""

    process: mp.process.BaseProcess
    phase: Synchronized[int]
    stop: Event
    out: mp.Queue[CameraResult]

    def set_phase(self, phase: int) -> None:
        self.phase.value = phase

    def finish(self, *, timeout: float = 60.0) -> CameraResult:
        """Stop the camera and take its figures; a camera that died (killed, crashed) is
        reported as such, with its exit code."""
        self.stop.set()
        deadline = time.monotonic() + timeout
        while True:
            try:
                result = self.out.get(timeout=0.5)
                break
            except queue.Empty:
                if not self.process.is_alive() or time.monotonic() > deadline:
                    self.process.kill()
                    raise RuntimeError(f"the good camera process ended without its figures "
                                       f"(exit code {self.process.exitcode})") from None
        self.process.join(timeout=timeout)
        return result


def start_camera(endpoint: str, prefix: str, *, fps: float, timeout: float = 60.0) -> Camera:
    """Start the camera process (spawned: no Zenoh state inherited) and wait until it listens."""
    ctx = mp.get_context("spawn")
    phase: Synchronized[int] = ctx.Value("i", FIRST)
    stop, ready = ctx.Event(), ctx.Event()
    out: mp.Queue[CameraResult] = ctx.Queue()
    proc = ctx.Process(target=_run, args=(endpoint, prefix, fps, phase, stop, ready, out),
                       name="fuzz-good-camera", daemon=True)
    proc.start()
    if not ready.wait(timeout):
        proc.kill()
        raise RuntimeError(f"the good camera process did not connect to {endpoint} in {timeout} s")
    return Camera(proc, phase, stop, out)
