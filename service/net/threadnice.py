"""Zenoh's receiving threads yield the CPU to the pipeline (``service.transport_nice``).

Under a flood of large messages (hostile, or many cameras at once) Zenoh's transport threads
in the service's process read, defragment and hand over hundreds of MB a second; on a small
machine they then take the cores the workers detect on, and every camera's latency grows.
Giving those threads a higher nice value lets the workers run first while the transport
still gets every idle moment: the frames of admitted cameras are cheap to receive, and
what a flood brings beyond the newest frame of each source is refused or replaced anyway.
With Zenoh's blocking congestion control, a sender that floods is then slowed by the
backpressure instead of the service.

Linux only (per-thread nice values through ``/proc/self/task``); elsewhere nothing is done.
The threads are found by the names Zenoh's runtime gives them (``rx-0``, ``acc-0``, ...); a
light watcher renices any that appear later.  Zenoh's ``tx`` threads send the detections, so
they keep the process's own nice value: new threads inherit the value of the thread that
starts them, so a ``tx`` thread started by a reniced one is set back (where the process may
lower a nice value: as root, or within ``RLIMIT_NICE``; else it stays and is logged once).
"""

from __future__ import annotations

import logging
import os
import threading
from pathlib import Path

__all__ = ["MAX_NICE", "SENDING_THREADS", "TRANSPORT_THREADS", "TransportNice", "renice_threads"]

log = logging.getLogger(__name__)

TRANSPORT_THREADS = ("rx-", "acc-", "net-", "app-")
"""Name prefixes of Zenoh's runtime threads that receive (not ``tx-``: replies go out there)."""
SENDING_THREADS = ("tx-",)
"""Name prefixes of Zenoh's threads kept at the process's own nice value."""
_TASKS = Path("/proc/self/task")
MAX_NICE = 19
"""The largest nice value Linux has."""
_WATCH_S = 1.0  # how often new transport threads are looked for (a /proc listing: ~50 us)


def renice_threads(nice: int, *, prefixes: tuple[str, ...] = TRANSPORT_THREADS,
                   tasks: Path = _TASKS, lower: bool = False) -> list[str]:
    """Set the nice value of this process's threads whose name starts with one of
    ``prefixes`` to ``nice``: only raising it, or with ``lower`` only lowering it (which
    needs the right to: :class:`PermissionError` is raised then); returns the names changed."""
    changed: list[str] = []
    try:
        entries = list(tasks.iterdir())
    except OSError:
        return changed  # no /proc (not Linux): nothing to do
    for task in entries:
        try:
            name = (task / "comm").read_text().strip()
            if not name.startswith(prefixes):
                continue
            tid = int(task.name)
            now = os.getpriority(os.PRIO_PROCESS, tid)
            if (now > nice) if lower else (now < nice):
                os.setpriority(os.PRIO_PROCESS, tid, nice)
                changed.append(name)
        except PermissionError:
            raise
        except (OSError, ValueError):
            continue  # the thread ended meanwhile
    return changed


class TransportNice:
    """Run Zenoh's receiving threads ``nice`` steps nicer than the process (at most 19), now
    and, until :meth:`stop`, any that appear later; its sending threads as the process."""

    def __init__(self, nice: int, *, every_s: float = _WATCH_S) -> None:
        self.nice = nice
        self._own = os.getpriority(os.PRIO_PROCESS, 0) if hasattr(os, "getpriority") else 0
        self._target = min(self._own + nice, MAX_NICE)
        self._may_lower = True
        self._every_s = every_s
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def start(self) -> TransportNice:
        if self.nice <= 0 or not hasattr(os, "setpriority"):
            return self
        if changed := self._renice():
            log.info("Zenoh's receiving threads at nice %d: %s", self._target, ", ".join(sorted(changed)))
        self._thread = threading.Thread(target=self._watch, name="rgbd-transport-nice", daemon=True)
        self._thread.start()
        return self

    def _watch(self) -> None:
        while not self._stop.wait(self._every_s):
            if changed := self._renice():
                log.debug("reniced %s", ", ".join(changed))

    def _renice(self) -> list[str]:
        if self._stop.is_set():
            return []
        try:
            changed = renice_threads(self._target)
        except PermissionError as err:  # a sandbox that forbids it: detection goes on as it is
            self._stop.set()
            log.warning("Zenoh's receiving threads left at their nice value (service.transport_nice "
                        "= %d not applied: %s); under a flood they compete with detection", self.nice, err)
            return []
        if self._may_lower:
            try:
                changed += renice_threads(self._own, prefixes=SENDING_THREADS, lower=True)
            except PermissionError:
                self._may_lower = False
                log.warning("Zenoh's sending threads stay at nice %d (started by a reniced thread; "
                            "lowering it back needs the right to): replies may wait while the "
                            "cores are busy", self._target)
        return changed

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
            self._thread = None
