"""Threads or processes: does the GIL serialise two pipelines on this machine's two cores?

In one run, on real frames (``tests/segmentation/real_scenes.py``: desk_1, desk_2, tum_office,
uois_1, uois_2) and generated 640x480 scenes with 8 objects, the whole pipeline
(``service.pipeline.Pipeline``, default settings and model) is run saturated, frames back to
back, for ``--seconds`` each:

- **1 thread**: one Pipeline in this process (the baseline);
- **2 threads**: two Pipelines in this process (``ThreadPoolExecutor``), each over the frames
  from a different starting point, so the two run different frames at any moment;
- **2 processes**: two ``spawn`` processes, each building its Pipeline once; the frames are
  written once into one ``multiprocessing.shared_memory`` block, which the workers read
  without a copy.

each without and with tracking, and prints frames/s, the ratios against the 1-thread
baseline of the same run, the CPU the run used (cores busy = CPU seconds / wall seconds) and
each stage's median time (``Detections.timings_ms``).  A stage that slows with 2 threads
but not with 2 processes is waiting for the GIL; one that slows in both is waiting for a core.
Last, what processes would cost: their start-up and model load, their resident memory, and
per frame the copy into shared memory and the pickled detections coming back.

    python bench/parallel.py [--seconds 6] [--cv-threads N] [--switch-ms MS]

(run from the repository root; ``--cv-threads`` calls ``cv2.setNumThreads`` in every worker,
OpenCV's default here is one thread per core; ``--switch-ms`` sets the threads' GIL switch
interval, ``sys.setswitchinterval``).
"""

from __future__ import annotations

import argparse
import dataclasses
import multiprocessing as mp
import os
import pickle
import statistics
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from multiprocessing.shared_memory import SharedMemory
from multiprocessing.synchronize import Barrier as MpBarrier
from pathlib import Path
from typing import Any

# run as a script, bench/ comes first on sys.path and bench/segmentation.py would shadow the
# ``segmentation`` package; the repository root is needed for tests.segmentation.real_scenes
ROOT = Path(__file__).resolve().parents[1]
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import cv2
import numpy as np

from segmentation.frame import Frame, Intrinsics
from segmentation.synthetic import SceneConfig, generate_scene
from service.pipeline import Pipeline, PipelineSettings

REAL = ("desk_1", "desk_2", "tum_office", "uois_1", "uois_2")
GENERATED_SEEDS = (0, 1, 2)
STAGES = ("segment", "measure", "crop", "classify", "track", "total")
FRAME_NS = 33_333_333


@dataclass(frozen=True, slots=True)
class FrameSpec:
    """Where one frame's arrays sit in the shared block, and what else makes the Frame."""

    source: str
    height: int
    width: int
    color_offset: int
    depth_offset: int
    intrinsics: Intrinsics


@dataclass(frozen=True, slots=True)
class RunResult:
    """One worker's share of a timed run."""

    frames: int
    seconds: float
    cpu_s: float
    """CPU seconds of the worker's process over the run (processes only; 0 for threads)."""
    timings: list[dict[str, float]]
    rss_mb: float = 0.0
    uss_mb: float = 0.0
    ready_s: float = 0.0
    """From the process start to its pipeline built and warmed (processes only)."""


def load_frames() -> list[Frame]:
    from tests.segmentation.real_scenes import load_scene  # the repository's test data

    frames = [load_scene(name) for name in REAL]
    cfg = SceneConfig(width=640, height=480, n_objects=(8, 8))
    frames += [dataclasses.replace(generate_scene(cfg, seed=s)[0], source=f"generated_{s}")
               for s in GENERATED_SEEDS]
    return frames


def settings(track: bool) -> PipelineSettings:
    return PipelineSettings(track=track)


def stamped(frame: Frame, i: int) -> Frame:
    """``frame`` as the ``i``-th of its source: the tracker sees time move on."""
    return dataclasses.replace(frame, sequence=i, timestamp_ns=i * FRAME_NS)


def run_loop(pipe: Pipeline, frames: list[Frame], start: int, t_start: float,
             seconds: float) -> tuple[int, float, list[dict[str, float]]]:
    """Frames back to back from ``frames[start]`` on, from ``t_start`` for ``seconds``."""
    n, k = 0, 0
    timings: list[dict[str, float]] = []
    deadline = t_start + seconds
    while time.perf_counter() < t_start:
        time.sleep(0.0005)
    while True:
        f = frames[(start + k) % len(frames)]
        det = pipe(stamped(f, 1000 + k))
        timings.append(dict(det.timings_ms))
        n, k = n + 1, k + 1
        now = time.perf_counter()
        if now >= deadline:
            return n, now - t_start, timings


def warm(pipe: Pipeline, frames: list[Frame]) -> None:
    for i in range(2):
        for j, f in enumerate(frames):
            pipe(stamped(f, i * len(frames) + j))


def memory_mb() -> tuple[float, float]:
    """(RSS, USS) of this process in MB: resident, and resident pages no other process maps."""
    rss = uss = 0.0
    with open("/proc/self/smaps_rollup") as fh:
        for line in fh:
            key, _, rest = line.partition(":")
            kb = float(rest.split()[0]) if rest.split() else 0.0
            if key == "Rss":
                rss = kb / 1024
            elif key in ("Private_Clean", "Private_Dirty"):
                uss += kb / 1024
    return rss, uss


# ------------------------------------------------------------------------------ threads


def threads_run(pipes: list[Pipeline], frames: list[Frame], seconds: float) -> list[RunResult]:
    step = max(1, len(frames) // len(pipes))
    t_start = time.perf_counter() + 0.05
    c0 = time.process_time()
    with ThreadPoolExecutor(max_workers=len(pipes)) as ex:
        futs = [ex.submit(run_loop, p, frames, i * step, t_start, seconds)
                for i, p in enumerate(pipes)]
        out = [f.result() for f in futs]
    cpu = time.process_time() - c0
    return [RunResult(n, s, cpu / len(out), t) for n, s, t in out]


# ---------------------------------------------------------------------------- processes


def process_main(shm_name: str, specs: list[FrameSpec], track: bool, start: int,
                 cv_threads: int | None, t_spawn: float, ready: MpBarrier, go: MpBarrier,
                 t_start_box: Any,
                 seconds: float, out: Any) -> None:
    """A worker process: attach the frames, build and warm the pipeline, run, report."""
    if cv_threads is not None:
        cv2.setNumThreads(cv_threads)
    shm = SharedMemory(name=shm_name)
    try:
        frames = [frame_from_shm(shm, s) for s in specs]
        pipe = Pipeline(settings(track))
        warm(pipe, frames)
        ready_s = time.perf_counter() - t_spawn
        ready.wait()
        go.wait()
        t_start = float(t_start_box.value)
        c0 = time.process_time()
        n, secs, timings = run_loop(pipe, frames, start, t_start, seconds)
        cpu = time.process_time() - c0
        rss, uss = memory_mb()
        del frames
        out.put(RunResult(n, secs, cpu, timings, rss, uss, ready_s))
    finally:
        shm.close()


def frame_from_shm(shm: SharedMemory, s: FrameSpec) -> Frame:
    color = np.ndarray((s.height, s.width, 3), np.uint8, buffer=shm.buf, offset=s.color_offset)
    depth = np.ndarray((s.height, s.width), np.float32, buffer=shm.buf, offset=s.depth_offset)
    return Frame(color=color, depth=depth, intrinsics=s.intrinsics, source=s.source)


def to_shm(frames: list[Frame]) -> tuple[SharedMemory, list[FrameSpec]]:
    size = sum(f.color.nbytes + f.depth.nbytes for f in frames)
    shm = SharedMemory(create=True, size=size)
    specs, off = [], 0
    for f in frames:
        h, w = f.depth.shape
        c = np.ndarray(f.color.shape, np.uint8, buffer=shm.buf, offset=off)
        c[...] = f.color
        d = np.ndarray(f.depth.shape, np.float32, buffer=shm.buf, offset=off + f.color.nbytes)
        d[...] = f.depth
        specs.append(FrameSpec(f.source, h, w, off, off + f.color.nbytes, f.intrinsics))
        off += f.color.nbytes + f.depth.nbytes
        del c, d
    return shm, specs


def processes_run(n: int, shm: SharedMemory, specs: list[FrameSpec], track: bool,
                  cv_threads: int | None, seconds: float) -> list[RunResult]:
    ctx = mp.get_context("spawn")
    ready, go = ctx.Barrier(n + 1), ctx.Barrier(n + 1)
    t_start_box = ctx.Value("d", 0.0)
    out = ctx.Queue()
    step = max(1, len(specs) // n)
    t_spawn = time.perf_counter()
    procs = [ctx.Process(target=process_main,
                         args=(shm.name, specs, track, i * step, cv_threads, t_spawn, ready, go,
                               t_start_box, seconds, out))
             for i in range(n)]
    for p in procs:
        p.start()
    ready.wait()  # every worker has built and warmed its pipeline
    t_start_box.value = time.perf_counter() + 0.1
    go.wait()
    results = [out.get(timeout=seconds + 120) for _ in procs]
    for p in procs:
        p.join(timeout=30)
    return results


# ------------------------------------------------------------------------------ report


def fps(results: list[RunResult]) -> float:
    return sum(r.frames / r.seconds for r in results)


def stage_medians(results: list[RunResult]) -> dict[str, float]:
    rows = [t for r in results for t in r.timings]
    return {k: statistics.median(t[k] for t in rows) for k in STAGES if all(k in t for t in rows)}


def cores_busy(results: list[RunResult]) -> float:
    """CPU seconds over wall seconds: how many cores the run kept busy."""
    return sum(r.cpu_s for r in results) / max(r.seconds for r in results)


def handoff_costs(frames: list[Frame], track: bool) -> tuple[float, float, int]:
    """ms to copy one 640x480 frame into shared memory, ms to pickle+unpickle its detections,
    and their pickled size in bytes (what a process worker adds per frame)."""
    f = frames[0]
    shm = SharedMemory(create=True, size=f.color.nbytes + f.depth.nbytes)
    try:
        c = np.ndarray(f.color.shape, np.uint8, buffer=shm.buf)
        d = np.ndarray(f.depth.shape, np.float32, buffer=shm.buf, offset=f.color.nbytes)
        t = []
        for _ in range(50):
            t0 = time.perf_counter()
            c[...] = f.color
            d[...] = f.depth
            t.append(time.perf_counter() - t0)
        copy_ms = statistics.median(t) * 1000
        del c, d
    finally:
        shm.close()
        shm.unlink()
    det = Pipeline(settings(track))(f)
    t = []
    for _ in range(50):
        t0 = time.perf_counter()
        b = pickle.dumps(det, protocol=pickle.HIGHEST_PROTOCOL)
        pickle.loads(b)
        t.append(time.perf_counter() - t0)
    return copy_ms, statistics.median(t) * 1000, len(b)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=6.0, help="timed seconds per case")
    ap.add_argument("--cv-threads", type=int, default=None,
                    help="cv2.setNumThreads in every worker (default: OpenCV's own)")
    ap.add_argument("--switch-ms", type=float, default=None,
                    help="sys.setswitchinterval for the threads (default: Python's, 5 ms)")
    args = ap.parse_args()
    if args.cv_threads is not None:
        cv2.setNumThreads(args.cv_threads)
    if args.switch_ms is not None:
        sys.setswitchinterval(args.switch_ms / 1000)
    frames = load_frames()
    shm, specs = to_shm(frames)
    print(f"{os.cpu_count()} cpus, load average {os.getloadavg()[0]:.2f}, "
          f"cv2 threads {cv2.getNumThreads()}, switch interval "
          f"{sys.getswitchinterval() * 1000:g} ms; {len(frames)} frames "
          f"({', '.join(f.source for f in frames)}), {args.seconds:g} s a case")
    try:
        for track in (False, True):
            print(f"\ntrack={track}")
            t0 = time.perf_counter()
            p1 = Pipeline(settings(track))
            p2 = Pipeline(settings(track))
            build_s = (time.perf_counter() - t0) / 2
            for p in (p1, p2):
                warm(p, frames)
            rows: list[tuple[str, list[RunResult]]] = []
            rows.append(("1 thread", threads_run([p1], frames, args.seconds)))
            rows.append(("2 threads", threads_run([p1, p2], frames, args.seconds)))
            rows.append(("2 processes", processes_run(2, shm, specs, track, args.cv_threads,
                                                      args.seconds)))
            base = fps(rows[0][1])
            stages = [k for k in STAGES if k in stage_medians(rows[0][1])]
            print(f"{'case':<12} {'frames/s':>8} {'ratio':>6} {'cores':>5} | median ms: "
                  + " ".join(f"{k:>8}" for k in stages))
            for name, res in rows:
                med = stage_medians(res)
                print(f"{name:<12} {fps(res):8.1f} {fps(res) / base:5.2f}x "
                      f"{cores_busy(res):5.2f} |            "
                      + " ".join(f"{med[k]:8.2f}" for k in stages))
            a = stage_medians(rows[0][1])
            b = stage_medians(rows[1][1])
            c = stage_medians(rows[2][1])
            print("stage slow-down vs 1 thread: "
                  + ", ".join(f"{k} {b[k] / a[k]:.2f}x threads / {c[k] / a[k]:.2f}x processes"
                              for k in stages if a[k] > 0.05))
            procs = rows[2][1]
            rss, uss = memory_mb()
            copy_ms, pickle_ms, nbytes = handoff_costs(frames, track)
            print(f"processes: ready (spawn, imports, model load, warm-up) "
                  f"{', '.join(f'{r.ready_s:.1f}' for r in procs)} s; RSS "
                  f"{', '.join(f'{r.rss_mb:.0f}' for r in procs)} MB, of it private "
                  f"{', '.join(f'{r.uss_mb:.0f}' for r in procs)} MB (this process: RSS "
                  f"{rss:.0f}, private {uss:.0f} MB, with 2 pipelines); Pipeline() here "
                  f"{build_s * 1000:.0f} ms")
            print(f"per frame a process worker would add: copy into shared memory "
                  f"{copy_ms:.2f} ms (640x480 bgr8 + float32 depth), detections pickled and "
                  f"back {pickle_ms:.2f} ms ({nbytes} bytes)")
    finally:
        shm.close()
        shm.unlink()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
