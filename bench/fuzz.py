"""A fuzz and fault run against ``serve``: malformed messages of every kind beside a good camera.

Starts ``rgbd-detect serve`` as a separate process on 127.0.0.1 (multicast off, its log
captured), times a good source publishing generated 640x480 frames at ``--good-fps`` alone
("quiet"; the camera is a process of its own with its own Zenoh session and link, as another
device would be: bench/fuzz_camera.py), then publishes ``--messages`` malformed messages
(bounded by ``--max-seconds``) while the good source goes on, and prints:

- crashes (the service process gone) and tracebacks in its log (internal errors not caught);
- per kind of malformed message: sent, answered on the source's ``errors`` key, and the error
  kinds seen (``wire``: the protocol error of a bad frame, ``limit``: a refused source);
- the good source's frames answered and its latency p99, quiet and during the fuzz: the
  fuzzer sends in windows of ``--window`` seconds with quiet windows of half that between
  them, so the quiet p99 is measured at the same time as the busy one (frames sent in one
  phase and answered in another are left out);
- the service's RSS at start (model loaded), warm (after the quiet phase, before the fuzz),
  peak (sampled every 20 ms) and end (after ``--settle`` seconds).

Kinds: random bytes; valid messages truncated, bit-flipped, with header fields at or past
their limits (sizes 0, negative, 2^31, NaN, inf, strings, missing keys, deep nesting);
PNG/JPEG headers claiming 65535 x 65535 images (image bombs); tall frames (1 x 8,294,400);
inf and negative depth in 32FC1; NaN depth (no reading: a valid message, answered with
detections, not an error); junk source
names (``@admin``, spaces, 201 characters); and, with ``--oversize N``, N messages larger than
the service's ``max_bytes``, which Zenoh drops in transport (no answer expected, by design:
docs/protocol.md §2.4).  Messages go round-robin to ``--sources`` source names, so source
slots are exercised too.

    python bench/fuzz.py [--messages 10000] [--rate 400] [--oversize 3] [--json]

Exit status 1 when the service crashed, a traceback was logged, a malformed message was
neither answered nor counted as dropped by the service (newest frame wins: a frame replaced by
a newer one of its source before a worker took it), or the good source lost a frame; else 0.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import zenoh

ROOT = Path(__file__).resolve().parent.parent
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from bench.fuzz_camera import FIRST, FUZZ, GAP, GOOD, QUIET, CameraResult, start_camera
from bench.fuzz_kinds import KINDS, VALID_KINDS
from segmentation.frame import Frame
from segmentation.synthetic import SceneConfig, generate_scene
from service.net.client import open_session, status
from service.net.config import ZenohSettings
from service.net.messages import detections_from_json
from service.net.wire import encode_frame
from service.net.wireheader import MAX_MESSAGE_BYTES

BLOCK = zenoh.CongestionControl.BLOCK  # the client waits rather than drop: every message arrives
PREFIX = "fuzz"
START_S = 3.0  # model load before the first frame
QUIET_S = 10.0  # the good source alone before the fuzz (warm, and a first quiet p99)
WINDOW_S = 6.0  # the fuzzer sends for this long, then pauses (GAP_S, then QUIET_SHARE x this)
GAP_S = 1.0  # after a sending window: the junk still queued is answered (not counted either way)
#: the quiet windows between sending windows are this share of a sending window long: the
#: quiet p99 is then measured at the same time as the busy one, and a shared machine's
#: minute-to-minute drift (quiet p99 43-71 ms in one afternoon) falls on both alike
QUIET_SHARE = 0.5
#: the good source's first answers (model warm-up, first allocations: 50-130 ms against a
#: steady 25-35 ms here) are left out of its quiet p99, which would otherwise be their maximum
WARMUP_FRAMES = 3
ANSWER_WAIT_S = 3.0  # after the last message, answers still counted this long
RSS_EVERY_S = 0.02



def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    return math.nan


VALID_EVERY = 50  # one message in this many is a valid one (a whole pipeline run, not cheap)
#: source names the protocol forbids that Zenoh still delivers (a chunk starting with @ is
#: matched by no wildcard, so the service never sees "@admin"; * $ ? # make no valid key)
JUNK_SOURCES = ("two words", "x" * 201, "tab\tname", "cam\x7f", "a/ b")
JUNK_EVERY = 97  # every this many messages, one goes to a junk source name
# the tall frames (made once, bench/fuzz_kinds.py) go to Zenoh as one ZBytes each, made once:
# copying 41 MB into a new ZBytes on every put cost the fuzzer ~35 ms of CPU a tall frame (half
# a core at 15 a second), which on one machine the service would pay for; an attacker's own
# machine would not
REUSED_KINDS = frozenset({"tall frame"})


@dataclass
class Tally:
    sent: Counter[str] = field(default_factory=Counter)
    answered: Counter[str] = field(default_factory=Counter)
    error_kinds: dict[str, Counter[str]] = field(default_factory=dict)
    good_sent: int = 0
    good_camera: CameraResult = field(default_factory=CameraResult)
    lock: threading.Lock = field(default_factory=threading.Lock)


def good_frames() -> list[Frame]:
    cfg = SceneConfig(width=640, height=480, n_objects=(4, 8))
    return [generate_scene(cfg, seed=300 + i)[0] for i in range(4)]


def main() -> int:
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--messages", type=int, default=10_000, help="malformed messages to publish")
    ap.add_argument("--rate", type=float, default=400.0, help="malformed messages per second")
    ap.add_argument("--max-seconds", type=float, default=300.0, help="stop publishing after this")
    ap.add_argument("--sources", type=int, default=50, help="source names the messages go to")
    ap.add_argument("--good-fps", type=float, default=5.0, help="the good camera's frame rate")
    ap.add_argument("--oversize", type=int, default=3,
                    help=f"messages above max_bytes ({MAX_MESSAGE_BYTES >> 20} MiB), dropped by Zenoh")
    ap.add_argument("--quiet", type=float, default=QUIET_S,
                    help="seconds of the good source alone before the fuzz")
    ap.add_argument("--window", type=float, default=WINDOW_S,
                    help="seconds of each sending window; quiet windows of half that lie between")
    ap.add_argument("--settle", type=float, default=3.0, help="seconds before the end RSS")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--config", type=Path, default=None, help="service TOML file for serve")
    ap.add_argument("--only", action="append", default=None, metavar="KIND",
                    help=f"send only these kinds (repeatable): {', '.join(KINDS)}")
    ap.add_argument("--json", action="store_true", help="print one JSON object at the end")
    ap.add_argument("--no-reuse", dest="reuse", action="store_false",
                    help="copy every large message into Zenoh anew (the fuzzer's CPU doubles)")
    a = ap.parse_args()
    kinds_on = dict(KINDS) if not a.only else {k: KINDS[k] for k in a.only if k in KINDS}
    if a.only and len(kinds_on) != len(a.only):
        ap.error(f"--only: got {a.only}; accepted: {', '.join(KINDS)}")
    rng = np.random.default_rng(a.seed)
    frames = good_frames()
    valid = [encode_frame(f) for f in frames]
    valid32 = [encode_frame(f, depth_encoding="32FC1") for f in frames]
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    fd, log_name = tempfile.mkstemp(prefix="fuzz-serve-", suffix=".log")
    log = os.fdopen(fd, "wb")  # closed in the finally below
    proc = subprocess.Popen([sys.executable, "-m", "service", "serve", "--listen", endpoint,
                             "--no-multicast", "--prefix", PREFIX,
                             *(["--config", str(a.config)] if a.config else [])],
                            cwd=ROOT, stdout=log, stderr=log)
    t = Tally()
    rss: list[float] = []
    stop = threading.Event()

    def sample_rss() -> None:
        while not stop.is_set() and proc.poll() is None:
            rss.append(rss_mb(proc.pid))
            time.sleep(RSS_EVERY_S)

    def on_detections(sample: object) -> None:
        det, _ = detections_from_json(sample.payload.to_bytes())  # type: ignore[attr-defined]
        with t.lock:
            if det.source != GOOD:  # a malformed message that decoded after all (the good
                # camera times its own answers, in its own process)
                name = source_kind.get(det.source, "?")
                t.answered[name] += 1
                t.error_kinds.setdefault(name, Counter())["(detections)"] += 1

    def on_error(sample: object) -> None:
        err = json.loads(sample.payload.to_bytes())  # type: ignore[attr-defined]
        with t.lock:
            name = source_kind.get(str(err.get("source")), "?")
            t.answered[name] += 1
            t.error_kinds.setdefault(name, Counter())[str(err.get("kind"))] += 1

    source_kind: dict[str, str] = {}
    made_once: dict[int, tuple[bytes, zenoh.ZBytes]] = {}  # id -> the payload (kept) and ZBytes
    crashed = False
    try:
        with open_session(ZenohSettings(mode="peer", connect=(endpoint,), multicast=False)) as s:
            s.declare_subscriber(f"{PREFIX}/**/detections", on_detections)
            s.declare_subscriber(f"{PREFIX}/**/errors", on_error)
            time.sleep(START_S)
            threading.Thread(target=sample_rss, daemon=True).start()
            rss_start = rss_mb(proc.pid)

            # the good camera: another device, with its own process, session and link
            camera = start_camera(endpoint, PREFIX, fps=a.good_fps)
            time.sleep(a.quiet)
            rss_warm = rss_mb(proc.pid)  # the good source's frames have been through
            kinds = list(kinds_on.items()) + list(VALID_KINDS.items())
            started = t0 = time.perf_counter()
            camera.set_phase(FUZZ)
            sent_in_window = 0
            for i in range(a.messages):
                if time.perf_counter() - started > a.max_seconds or proc.poll() is not None:
                    break
                if time.perf_counter() - t0 > a.window:  # a quiet window, for the same-time baseline
                    camera.set_phase(GAP)
                    time.sleep(GAP_S)  # the junk still queued is answered
                    camera.set_phase(QUIET)
                    time.sleep(a.window * QUIET_SHARE)
                    camera.set_phase(FUZZ)
                    t0, sent_in_window = time.perf_counter(), 0
                k = i % len(kinds_on) if i % VALID_EVERY else len(kinds_on)  # valid now and then
                name, make = kinds[k]
                base = valid32[i % len(valid32)] if name.endswith(" depth") else valid[i % len(valid)]
                src = f"fz{k}x{(i // len(kinds)) % a.sources}"  # each kind its own sources
                if i % JUNK_EVERY == 0:  # a junk source name now and then, with a valid frame
                    src = JUNK_SOURCES[(i // JUNK_EVERY) % len(JUNK_SOURCES)]
                    name = "junk source"
                    payload = base
                else:
                    payload = make(rng, base)
                source_kind[src] = name
                out: bytes | zenoh.ZBytes = payload
                if a.reuse and name in REUSED_KINDS:  # (not setdefault: it would copy every time)
                    if (once := made_once.get(id(payload))) is None:
                        once = made_once[id(payload)] = (payload, zenoh.ZBytes(payload))
                    out = once[1]
                try:
                    s.put(f"{PREFIX}/{src}/frame", out, congestion_control=BLOCK)
                except Exception as err:  # noqa: BLE001 - a key Zenoh itself refuses
                    t.sent["refused by zenoh: " + type(err).__name__] += 1
                    continue
                t.sent[name] += 1
                sent_in_window += 1
                time.sleep(max(0.0, t0 + sent_in_window / a.rate - time.perf_counter()))
            for j in range(a.oversize):
                s.put(f"{PREFIX}/oversize/frame", bytes(MAX_MESSAGE_BYTES + 2**20 * (1 + j)),
                      congestion_control=BLOCK)
                t.sent["oversize (dropped by zenoh)"] += 1
            time.sleep(ANSWER_WAIT_S)
            dropped = sum(c.get("dropped", 0) for st in status(s, prefix=PREFIX)
                          for src, c in st["sources"].items() if src != GOOD)
            camera.set_phase(GAP)
            seen = camera.finish()
            t.good_sent, t.good_camera = seen.sent, seen
            stop.set()
            time.sleep(a.settle)
            rss_end = rss_mb(proc.pid) if proc.poll() is None else math.nan
            crashed = proc.poll() is not None
    finally:
        stop.set()
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
            proc.wait(timeout=30)
        log.close()
    text = Path(log_name).read_text(errors="replace")
    tracebacks = text.count("Traceback (most recent call last)")
    peak = max(rss, default=math.nan)
    return report(a, t, crashed, tracebacks, dropped, (rss_start, rss_warm, peak, rss_end), log_name)


def report(a: argparse.Namespace, t: Tally, crashed: bool, tracebacks: int, dropped: int,
           rss: tuple[float, float, float, float], log: str) -> int:
    """Print the run's figures; the exit status (see the module docstring)."""
    rss_start, rss_warm, rss_peak, rss_end = rss
    cam = t.good_camera
    first = cam.of(FIRST, skip=WARMUP_FRAMES)
    between = cam.of(QUIET)
    quiet = first + between
    busy = cam.of(FUZZ)

    def p99(v: list[float]) -> float:
        return float(np.percentile(v, 99)) if v else math.nan

    def p50(v: list[float]) -> float:
        return float(np.median(v)) if v else math.nan

    good_sent, good_answered = t.good_sent, len(cam.latency_ms)
    unanswered = {k: n - t.answered.get(k, 0) for k, n in t.sent.items()
                  if not k.startswith(("oversize", "refused")) and n > t.answered.get(k, 0)}
    # newest frame wins: a frame replaced by a newer one of its source before a worker took it
    # is counted as dropped in status, not answered; what is neither is lost
    lost = sum(unanswered.values()) - dropped
    result = {"crashed": crashed, "tracebacks": tracebacks, "sent": dict(t.sent),
              "answered": dict(t.answered),
              "error_kinds": {k: dict(v) for k, v in t.error_kinds.items()},
              "unanswered": unanswered, "dropped": dropped, "lost": lost,
              "good_sent": good_sent, "good_answered": good_answered,
              "good_p99_quiet_ms": p99(quiet), "good_p99_fuzz_ms": p99(busy),
              "good_p50_quiet_ms": p50(quiet), "good_p50_fuzz_ms": p50(busy),
              "good_p99_first_quiet_ms": p99(first), "good_p99_quiet_windows_ms": p99(between),
              "good_answers": {"first quiet": len(first), "quiet windows": len(between),
                               "fuzz": len(busy)},
              "rss_mb": {"start": rss_start, "warm": rss_warm, "peak": rss_peak, "end": rss_end},
              "log": log}
    if a.json:
        print(json.dumps(result))
    else:
        print(f"service: {'CRASHED' if crashed else 'kept serving'}; tracebacks in its log: "
              f"{tracebacks} ({log})")
        print(f"{'kind':<28} {'sent':>6} {'answered':>8}  error kinds")
        for k, n in t.sent.items():
            kinds = ", ".join(f"{e} {c}" for e, c in t.error_kinds.get(k, Counter()).items())
            print(f"{k:<28} {n:>6} {t.answered.get(k, 0):>8}  {kinds}")
        print(f"unanswered: {sum(unanswered.values())}, of which the service dropped {dropped} "
              f"(a newer frame of the same source replaced it); lost: {lost}")
        print(f"good source: {good_answered} of {good_sent} frames answered; p99 quiet "
              f"{p99(quiet):.1f} ms ({len(quiet)} answers: before the fuzz {p99(first):.1f} ms, "
              f"its first {WARMUP_FRAMES} left out, and in the quiet windows between its sending "
              f"windows {p99(between):.1f} ms), during the fuzz {p99(busy):.1f} ms ({len(busy)} "
              f"answers; {p99(busy) / p99(quiet):.2f}x); p50 {p50(quiet):.1f} and {p50(busy):.1f} ms")
        print(f"service RSS: at start {rss_start:.0f} MB, warm (before the fuzz) {rss_warm:.0f} MB, "
              f"peak {rss_peak:.0f} MB, end {rss_end:.0f} MB ({rss_end - rss_warm:+.0f} MB)")
    lost_good = good_answered < good_sent - 1  # the last frame may still be on its way
    return 1 if crashed or tracebacks or lost > 0 or lost_good else 0


if __name__ == "__main__":
    sys.exit(main())
