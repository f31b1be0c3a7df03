"""Service throughput, latency, memory and transport overhead over Zenoh loopback, in one run.

Starts ``rgbd-detect serve`` as a separate process on 127.0.0.1 (multicast off), publishes
generated 640x480 frames with 4-8 objects at a target rate from this process and measures:
sustained throughput (frames answered per second), latency from publish to detections
received (p50, p99), the service's RSS (start, end), the same pipeline called in-process
without Zenoh, then 1280x720 and 1920x1080, and 4 sources at once (at a quarter of the rate
each: staggered over the frame period as free-running cameras are, then in step, all four
frames at the same instant, the worst case for two cores), and 4 sources offering more than
the service can take ("saturated": its frames/s is the capacity of one instance).  Issue 17's
single-source cases follow: generated 640x480 frames with 8 objects offered as fast as the
service answers (``--in-flight`` frames unanswered at a time: the sustained frames/s of one
camera), the same at the frame rate (p99), and the two real TUM desk frames replayed at the
frame rate (every frame answered?)::

    python bench/service.py [--seconds 16] [--fps 30] [--frames-rss 10000] [--sizes 640x480]
                            [--worker-processes N] [--only-issue17]

Transport overhead ("overhead") = median latency over Zenoh / median time of the same
pipeline called in-process on the same frames.  The two are measured paired, one frame at a
time, one frame a slot at the frame rate: a frame over Zenoh and its reply waited for
("zenoh ms"), then the same scene in-process ("in-proc ms"), and so on.  This shared machine
drifts by 10-30 % from one second to the next; paired this way the drift falls on both
halves alike, and both sides idle the same two slots between frames, so they wake equally
cold (a pipeline called back to back runs with hot caches and is 10-15 % faster: "hot ms").
"95% range" is a bootstrap interval of the ratio over the pairs.

Both sides start from the arrays a camera driver hands over, bgr8 color and uint16
millimetre depth (the very values the client puts on the wire): in-process that is
``Frame.from_raw`` then the pipeline; over Zenoh it is the client's put, the service's
decode (which builds the same Frame) and pipeline, and the reply.  The ratio against the
pipeline call alone, on a Frame already built in float metres, is printed too ("vs pipe"):
the conversion to metres is the sensor format's cost, not the transport's, but that column
shows what it is worth.

The load columns come from publishing at the frame rate for ``--seconds``: frames/s, p50 and
p99 latency, the pipeline time the service itself reported ("svc ms"), the service's minor
page faults per frame ("faults": fresh pages from the kernel, see service/allocator.py) and
the network path alone ("net ms": the median over frames of latency minus the pipeline time
the service reported for that frame, so the pipeline's own variation drops out).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import signal
import socket
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]
if str(ROOT) not in sys.path:  # tests.segmentation.real_scenes: the real desk frames
    sys.path.insert(0, str(ROOT))

from bench.service_paired import (
    PAIR_TIMEOUT_S,
    PREFIX,
    Paired,
    camera_arrays,
    hot_ms,
    pause_until,
    run_paired,
)
from segmentation.frame import Frame
from segmentation.synthetic import SceneConfig, generate_scene
from service.allocator import keep_freed_blocks
from service.net.client import open_session, status
from service.net.config import ServiceSettings, ZenohSettings
from service.net.messages import detections_from_json
from service.net.publisher import FramePublisher
from service.pipeline import Pipeline

N_SCENES = 8  # distinct frames cycled through
WARMUP_S = 1.5  # seconds of load at each new frame size before measuring (not counted)
HOT_FRAMES = 120  # frames of the back-to-back in-process run
SATURATE_FPS = 25.0  # per source in the "saturated" case: 100 frames/s offered, above 2 cores


def minor_faults(pid: int) -> int:
    """Minor page faults of ``pid`` so far (fresh pages from the kernel)."""
    return int(Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[7])


def rss_mb(pid: int, field: str = "VmRSS") -> float:
    """``field`` of /proc/<pid>/status in MB (RssShmem: the part that is shared memory)."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith(f"{field}:"):
            return int(line.split()[1]) / 1024.0
    return float("nan")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def scenes(w: int, h: int, sources: list[str], objects: tuple[int, int] = (4, 8),
           ) -> dict[str, list[Frame]]:
    cfg = SceneConfig(width=w, height=h, n_objects=objects)
    base = [generate_scene(cfg, seed=200 + i)[0] for i in range(N_SCENES)]
    return {s: [Frame(f.color, f.depth, f.intrinsics, f.channel_order, 0, 0, s) for f in base]
            for s in sources}


@dataclass
class Load:
    """What a run of load gave: latencies and service pipeline times (ms)."""

    sent: int = 0
    elapsed_s: float = 0.0
    latency_ms: list[float] = field(default_factory=list)
    service_ms: list[float] = field(default_factory=list)

    def summary(self) -> dict[str, float]:
        arr = np.asarray(self.latency_ms) if self.latency_ms else np.asarray([np.nan])
        return {"sent": self.sent, "answered": len(self.latency_ms),
                "fps": len(self.latency_ms) / self.elapsed_s,
                "p50": float(np.percentile(arr, 50)), "p99": float(np.percentile(arr, 99)),
                "svc": float(np.nanmedian(self.service_ms)) if self.service_ms else float("nan"),
                "net": float(np.nanmedian(arr - np.asarray(self.service_ms)))
                if len(self.service_ms) == len(self.latency_ms) > 0 else float("nan")}


def run_load(publisher: FramePublisher, frames: dict[str, list[Frame]], fps: float,
             seconds: float, *, staggered: bool = False) -> Load:
    """Publish every source at ``fps`` for ``seconds``; latency by (source, sequence).

    Sources publish in step (all at the same instant: the worst case for a 2-core service) or,
    ``staggered``, spread evenly over the frame period, as free-running cameras tend to be."""
    sent: dict[tuple[str, int], int] = {}
    lat: list[float] = []
    lock = threading.Lock()

    svc: list[float] = []

    def on_sample(sample: object) -> None:
        now = time.perf_counter_ns()  # received; parsing it is the client's own cost
        det, _ = detections_from_json(sample.payload.to_bytes())  # type: ignore[attr-defined]
        with lock:
            t = sent.get((det.source, det.sequence))
            if t is not None:
                lat.append((now - t) / 1e6)
                svc.append(det.timings_ms.get("total", float("nan")))

    sub = publisher.session.declare_subscriber(f"{PREFIX}/**/detections", on_sample)
    n = int(seconds * fps)
    slots = [(k, j, s) for k in range(n) for j, s in enumerate(frames)]
    t0 = time.perf_counter()
    for k, j, s in slots:
        if staggered:
            pause_until(t0 + (k + j / len(frames)) / fps)
        fs = frames[s]
        f = fs[k % len(fs)]
        frame = Frame(f.color, f.depth, f.intrinsics, f.channel_order, k, k, s)
        message = publisher.encode(frame)  # the client's encoding is not the service's latency
        with lock:
            sent[(s, k)] = time.perf_counter_ns()
        publisher.send(message)
        if j == len(frames) - 1:
            pause_until(t0 + (k + 1) / fps)
    time.sleep(1.0)
    sub.undeclare()  # type: ignore[no-untyped-call]
    return Load(n * len(frames), time.perf_counter() - t0 - 1.0, lat, svc)


def run_closed_loop(publisher: FramePublisher, source: str, frames: list[Frame], seconds: float,
                    *, in_flight: int) -> Load:
    """One source offered as fast as the service answers: a new frame whenever fewer than
    ``in_flight`` are unanswered (a reply, or ``PAIR_TIMEOUT_S`` without one, frees a slot),
    for ``seconds``: the sustained frames/s of one camera that never waits for a clock."""
    sent: dict[int, int] = {}
    lat: list[float] = []
    svc: list[float] = []
    cond = threading.Condition()

    def on_sample(sample: object) -> None:
        now = time.perf_counter_ns()
        det, _ = detections_from_json(sample.payload.to_bytes())  # type: ignore[attr-defined]
        with cond:
            t = sent.pop(det.sequence, None)
            if t is not None:
                lat.append((now - t) / 1e6)
                svc.append(det.timings_ms.get("total", float("nan")))
            cond.notify()

    sub = publisher.session.declare_subscriber(f"{PREFIX}/{source}/detections", on_sample)
    t0 = time.perf_counter()
    k = 0
    while time.perf_counter() - t0 < seconds:
        f = frames[k % len(frames)]
        message = publisher.encode(Frame(f.color, f.depth, f.intrinsics, f.channel_order, k, k, source))
        with cond:
            while len(sent) >= in_flight:  # a reply frees a slot, so does a frame without one
                cond.wait(PAIR_TIMEOUT_S)  # for PAIR_TIMEOUT_S (dropped for a newer one, or lost)
                if sent and time.perf_counter_ns() - min(sent.values()) > PAIR_TIMEOUT_S * 1e9:
                    sent.pop(min(sent, key=sent.__getitem__))
            sent[k] = time.perf_counter_ns()
        publisher.send(message)
        k += 1
    elapsed = time.perf_counter() - t0
    time.sleep(PAIR_TIMEOUT_S)
    sub.undeclare()  # type: ignore[no-untyped-call]
    return Load(k, elapsed, lat, svc)


def real_desk_frames(source: str) -> list[Frame]:
    """The two real TUM desk frames (tests/data/slambook_rgbd/ch7) as ``source``'s frames."""
    from tests.segmentation.real_scenes import load_scene  # the repository's test data

    return [dataclasses.replace(load_scene(n), source=source) for n in ("desk_1", "desk_2")]


def print_load(label: str, r: dict[str, float]) -> None:
    print(f"{label:<26} {r['sent']:>6} {r['answered']:>8} {r['fps']:>8.1f} {r['p50']:>7.1f} "
          f"{r['p99']:>7.1f} {r['svc']:>7.1f}", flush=True)


@dataclass(frozen=True)
class Case:
    """One single-source case: the load summary, the paired measurement, the back-to-back
    in-process median (ms) and the service's minor page faults per frame of load."""

    load: dict[str, float]
    paired: Paired
    hot: float
    faults: float


def measure_case(publisher: FramePublisher, source: str, frames: list[Frame], fps: float,
                 seconds: float, pid: int) -> Case:
    """Load over Zenoh at ``fps`` for ``seconds``, then as many frames paired one by one with
    the in-process pipeline (:func:`run_paired`), then the in-process pipeline back to back."""
    pipeline = Pipeline()
    raw = camera_arrays(frames)
    hot_ms(pipeline, raw, k0=0, n=len(raw))  # model and buffers warm
    f0 = minor_faults(pid)
    load = run_load(publisher, {source: frames}, fps, seconds)
    faults = (minor_faults(pid) - f0) / max(1, load.sent)
    n = max(1, int(seconds * fps / 2))
    k = len(frames)
    paired = run_paired(publisher, pipeline, source, raw, fps, k0=k, n=n)
    hot = hot_ms(pipeline, raw, k0=k + 2 * n, n=min(n, HOT_FRAMES))
    return Case(load.summary(), paired, float(np.median(hot)), faults)


def print_service_counts(session: object) -> None:
    """The service's own counts per source (warm-up included): a frame sent but not answered
    is either dropped by the service (a newer one replaced it) or lost on the way."""
    for st in status(session, prefix=PREFIX):  # type: ignore[arg-type]
        print("service counts (in / out / dropped / rejected): " + ", ".join(
            f"{src} {c['frames_in']}/{c['frames_out']}/{c['dropped']}/{c['rejected']}"
            for src, c in st["sources"].items()))


def main() -> None:
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--seconds", type=float, default=16.0, help="seconds of load per case")
    ap.add_argument("--fps", type=float, default=30.0, help="publish rate per source")
    ap.add_argument("--frames-rss", type=int, default=2000,
                    help="frames for the RSS growth check (the goal is 10000)")
    ap.add_argument("--workers", type=int, default=ServiceSettings().workers,
                    help="the service's worker threads (serve --workers)")
    ap.add_argument("--worker-processes", type=int, default=ServiceSettings().worker_processes,
                    help="the service's worker processes (serve --worker-processes)")
    ap.add_argument("--only-issue17", action="store_true", help="only issue 17's single-source cases")
    ap.add_argument("--in-flight", type=int, default=2,
                    help="frames unanswered at once in the as-fast-as-answered case")
    ap.add_argument("--sizes", default="640x480,1280x720,1920x1080",
                    help="frame sizes WxH of the one-source cases, comma-separated")
    args = ap.parse_args()
    try:
        sizes = [(int(w), int(h)) for w, h in (wh.split("x") for wh in args.sizes.split(","))]
    except ValueError:
        ap.error(f"--sizes: got {args.sizes!r}; accepted: WxH[,WxH...], e.g. 640x480,1280x720")
    keep_freed_blocks(ServiceSettings().keep_freed_mb)  # the in-process baseline gets what serve gets
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    proc = subprocess.Popen([sys.executable, "-m", "service", "serve", "--listen", endpoint,
                             "--no-multicast", "--prefix", PREFIX, "--workers", str(args.workers),
                             "--worker-processes", str(args.worker_processes)], cwd=ROOT,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        with open_session(ZenohSettings(mode="peer", connect=(endpoint,), multicast=False)) as s:
            time.sleep(3.0 + 2.0 * args.worker_processes)  # model load
            rss0 = rss_mb(proc.pid)
            print(f"service RSS after start: {rss0:.0f} MB")
            print(f"{'':<26} {'load at the frame rate':^46}   "
                  f"{'paired, one by one with the pipeline in-process':^58}")
            print(f"{'case':<26} {'sent':>6} {'answered':>8} {'frames/s':>8} {'p50 ms':>7} "
                  f"{'p99 ms':>7} {'svc ms':>7} {'faults':>6} {'net ms':>6} | {'zenoh ms':>8} "
                  f"{'in-proc ms':>10} {'overhead':>8} {'95% range':>10} {'vs pipe':>7} {'hot ms':>7}")
            pub = FramePublisher(s, prefix=PREFIX)  # frames written into shared memory
            cases = [(w, h, pub, f"{w}x{h} 1 source @{args.fps:.0f}") for w, h in sizes
                     if not args.only_issue17]
            plain = FramePublisher(s, prefix=PREFIX, shm_mb=0)  # put(bytes): what shm saves
            if (640, 480) in sizes and not args.only_issue17:
                cases.insert(sizes.index((640, 480)) + 1, (640, 480, plain, "640x480 plain bytes"))
            for w, h, publisher, label in cases:
                src = f"cam{w}x{h}" + ("" if publisher is pub else "plain")
                fr = scenes(w, h, [src])
                run_load(publisher, fr, args.fps, WARMUP_S)  # first frames of a size: buffers, caches
                c = measure_case(publisher, src, fr[src], args.fps, args.seconds, proc.pid)
                r, pr = c.load, c.paired
                lo, hi = pr.interval()
                print(f"{label:<26} {r['sent']:>6} {r['answered']:>8} {r['fps']:>8.1f} "
                      f"{r['p50']:>7.1f} {r['p99']:>7.1f} {r['svc']:>7.1f} {c.faults:>6.0f} "
                      f"{r['net']:>6.1f} | {np.nanmedian(pr.zenoh_ms):>8.1f} "
                      f"{np.median(pr.in_process_ms):>10.1f} {pr.overhead():>7.2f}x "
                      f"{lo:>5.2f}-{hi:.2f} "
                      f"{np.nanmedian(pr.zenoh_ms) / np.median(pr.pipeline_ms):>6.2f}x "
                      f"{c.hot:>7.1f}", flush=True)
                if missing := int(np.isnan(pr.zenoh_ms).sum()):
                    print(f"  paired: {missing} of {len(pr.zenoh_ms)} frames got no reply within "
                          f"{PAIR_TIMEOUT_S} s (left out of the overhead)", flush=True)
            # issue 17's single-source cases: 8 generated objects offered as fast as answered
            # and at the frame rate, then the real TUM desk frames at the frame rate
            eight = scenes(640, 480, ["eight"], objects=(8, 8))["eight"]
            run_load(pub, {"eight": eight}, args.fps, WARMUP_S)
            print_load("640x480 8 obj as answered", run_closed_loop(
                pub, "eight", eight, args.seconds, in_flight=args.in_flight).summary())
            print_load(f"640x480 8 obj @{args.fps:.0f}",
                       run_load(pub, {"eight": eight}, args.fps, args.seconds).summary())
            desk = real_desk_frames("desk")
            run_load(pub, {"desk": desk}, args.fps, WARMUP_S)
            print_load(f"real TUM desk @{args.fps:.0f}",
                       run_load(pub, {"desk": desk}, args.fps, args.seconds).summary())
            if args.only_issue17:
                return print_service_counts(s)
            # a quarter of the rate each, staggered and in step; then more than two cores can
            # take (SATURATE_FPS each, staggered): frames/s is the capacity, the rest dropped
            for rate, staggered, how in ((args.fps / 4, True, "staggered"),
                                         (args.fps / 4, False, "in step"),
                                         (SATURATE_FPS, True, "saturated")):
                fr = scenes(640, 480, [f"{how.replace(' ', '')}{i}" for i in range(4)])
                r = run_load(pub, fr, rate, args.seconds, staggered=staggered).summary()
                print(f"{f'640x480 4 @{rate:.1f} {how}':<26} {r['sent']:>6} "
                      f"{r['answered']:>8} {r['fps']:>8.1f} {r['p50']:>7.1f} {r['p99']:>7.1f}",
                      flush=True)
            rss1 = rss_mb(proc.pid)
            fr = scenes(640, 480, ["rss"])
            r = run_load(pub, fr, args.fps, args.frames_rss / args.fps).summary()
            rss2 = rss_mb(proc.pid)
            print(f"RSS: start {rss0:.0f} MB, after the cases {rss1:.0f} MB, after "
                  f"{r['sent']} more frames {rss2:.0f} MB (growth {rss2 - rss1:+.0f} MB); of it "
                  f"{rss_mb(proc.pid, 'RssShmem'):.0f} MB are pages of the client's shared-memory "
                  "pool that the service read frames from")
            print_service_counts(s)
            print(f"frames sent through shared memory: {pub.shm_frames}, as plain bytes: "
                  f"{pub.plain_frames} (and {plain.plain_frames} in the plain-bytes case)")
    finally:
        proc.send_signal(signal.SIGTERM)
        proc.wait(timeout=30)
        print(json.dumps({"service_exit_code": proc.returncode}))


if __name__ == "__main__":
    main()
