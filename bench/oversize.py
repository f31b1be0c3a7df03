"""Oversize messages against ``serve``: the service's memory before, at peak and after (issue 18).

Zenoh's receive limit (``transport/link/rx/max_message_size``) is the service's ``max_bytes``
(64 MiB) plus 64 KiB (service/net/config.py), so Zenoh drops a larger message while its
fragments arrive instead of reassembling it whole.  This starts ``rgbd-detect serve`` on
127.0.0.1 (multicast off), publishes bursts of oversize messages from a client that stands
for another machine (shared memory off: everything goes over tcp) and prints the service's
resident set (VmRSS, sampled every 10 ms) before, at peak and 2 s after each burst, and
whether a good frame is answered right after::

    python bench/oversize.py [--sizes-mb 200,500] [--burst 3]

Must hold: after each burst the resident set is within 100 MB of its level before it.
"""

from __future__ import annotations

import argparse
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]

import zenoh

from segmentation.frame import Frame
from segmentation.synthetic import SceneConfig, generate_scene
from service.net.client import detect, open_session, status
from service.net.config import ZenohSettings

PREFIX = "oversize"
INSTANCE = "oversize-bench"
MUST_HOLD_MB = 100.0  # after a burst, RSS within this of before
SETTLE_S = 2.0  # after a burst, before "after" is read
SAMPLE_S = 0.01  # RSS sampling period
START_TIMEOUT_S = 60.0  # the service's token appears within this (model load)
PRIORITIES = tuple(getattr(zenoh.Priority, p) for p in (
    "REAL_TIME", "INTERACTIVE_HIGH", "INTERACTIVE_LOW", "DATA_HIGH", "DATA", "DATA_LOW", "BACKGROUND"))
NO_SHM = "{ transport: { shared_memory: { enabled: false } } }"


def rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    return float("nan")


class Peak:
    """The highest RSS of ``pid`` seen by a sampling thread, while ``with`` lasts."""

    def __init__(self, pid: int) -> None:
        self.pid, self.mb, self._stop = pid, 0.0, threading.Event()
        self._thread = threading.Thread(target=self._sample, daemon=True)

    def _sample(self) -> None:
        while not self._stop.wait(SAMPLE_S):
            self.mb = max(self.mb, rss_mb(self.pid))

    def __enter__(self) -> Peak:
        self.mb = rss_mb(self.pid)
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join()


def wait_token(session: zenoh.Session) -> None:
    deadline = time.monotonic() + START_TIMEOUT_S
    while time.monotonic() < deadline:
        if list(session.liveliness().get(f"{PREFIX}/@service/{INSTANCE}", timeout=0.5)):
            return
    raise SystemExit("the service did not come up")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sizes-mb", default="200,500", help="message sizes (MB), comma-separated")
    ap.add_argument("--burst", type=int, default=3, help="messages per burst")
    ap.add_argument("--priorities", action="store_true",
                    help="spread each burst over Zenoh's 7 priorities (a reassembly buffer each)")
    args = ap.parse_args()
    sizes = [int(s) for s in args.sizes_mb.split(",")]
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        endpoint = f"tcp/127.0.0.1:{s.getsockname()[1]}"
    tmp = Path(tempfile.mkdtemp())
    cfg, toml = tmp / "client.json5", tmp / "service.toml"
    cfg.write_text(NO_SHM)
    toml.write_text(f'[service]\ninstance = "{INSTANCE}"\n')
    proc = subprocess.Popen([sys.executable, "-m", "service", "serve", "--listen", endpoint, "--no-multicast",
                             "--prefix", PREFIX, "--config", str(toml)], cwd=ROOT,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    f = generate_scene(SceneConfig(n_objects=(3, 3)), seed=1)[0]
    good = Frame(f.color, f.depth, f.intrinsics, f.channel_order, source="good")
    ok = True
    try:
        with open_session(ZenohSettings(config_file=str(cfg), mode="peer", connect=(endpoint,),
                                        multicast=False)) as session:
            wait_token(session)
            detect(session, good, prefix=PREFIX, timeout=30)  # warm
            time.sleep(SETTLE_S)
            print(f"{'burst':>14} {'before MB':>9} {'peak MB':>8} {'after MB':>8} {'after-before':>12} "
                  f"{'put s':>6} {'good frame':>10}")
            for mb in sizes:
                payload = bytes(mb * 10**6)
                before = rss_mb(proc.pid)
                with Peak(proc.pid) as peak:
                    t0 = time.perf_counter()
                    for i in range(args.burst):
                        session.put(f"{PREFIX}/junk{mb}_{i}/frame", payload,
                                    congestion_control=zenoh.CongestionControl.BLOCK,
                                    priority=PRIORITIES[i % len(PRIORITIES)] if args.priorities
                                    else zenoh.Priority.DEFAULT)
                    put_s = time.perf_counter() - t0
                    time.sleep(SETTLE_S)
                    after = rss_mb(proc.pid)
                del payload
                t1 = time.perf_counter()
                det, _ = detect(session, good, prefix=PREFIX, timeout=30)
                answer = f"{(time.perf_counter() - t1) * 1e3:.0f} ms" if det.source == "good" else "no"
                ok &= after - before <= MUST_HOLD_MB
                print(f"{args.burst:>3} x {mb:>4} MB {before:9.0f} {peak.mb:8.0f} {after:8.0f} "
                      f"{after - before:+12.0f} {put_s:6.1f} {answer:>10}")
            (st,) = status(session, prefix=PREFIX)
            seen = sorted(k for k in st["sources"] if "junk" in k)
            print(f"junk sources the service saw: {seen or 'none'} (Zenoh dropped them on arrival)")
    finally:
        proc.terminate()
        proc.wait(timeout=30)
    print(f"must hold (after within {MUST_HOLD_MB:.0f} MB of before): {'yes' if ok else 'NO'}")


if __name__ == "__main__":
    main()
