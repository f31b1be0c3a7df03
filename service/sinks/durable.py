"""An append-only file that a background thread makes durable at least every interval.

Writers append whole lines under a lock into a large user-space buffer (cheap: a memory
copy); every ``sync_interval_s`` a daemon thread moves the buffer to the kernel (``flush``,
which is what survives SIGKILL) and then ``fsync``s it (which survives a power cut), the
fsync outside the lock so writers never wait for the disk.  So whatever was written more
than one interval (plus one fsync) ago is on disk even if no further write ever arrives.

Opening takes an exclusive ``flock`` (POSIX) so two processes never interleave one log,
and terminates a torn last line left by a crash with a newline, so new lines never glue
onto the fragment (readers then skip the fragment as one unreadable line).
"""

from __future__ import annotations

import logging
import os
import sys
import threading
from pathlib import Path

from segmentation.core.errors import ValidationError, describe
from service.sinks.base import SinkError

if sys.platform != "win32":
    import fcntl

__all__ = ["BUFFER_BYTES", "DurableAppender", "head_line", "tail_lines"]

log = logging.getLogger("rgbd_detect.sinks")

#: user-space buffer: large, so syscalls are rare and durability rests on the sync thread
BUFFER_BYTES = 1 << 20
#: bytes read from the end of a file to find its last complete lines
TAIL_BYTES = 1 << 16
_NEWLINE = b"\n"


class DurableAppender:
    """Append-only lines with a background flush + fsync every ``sync_interval_s``."""

    def __init__(self, path: str | os.PathLike[str], *, sync_interval_s: float,
                 buffer_bytes: int = BUFFER_BYTES) -> None:
        if not (isinstance(sync_interval_s, (int, float)) and sync_interval_s > 0):
            raise ValidationError("sync_interval_s", describe(sync_interval_s), "seconds > 0")
        self.path = Path(path)
        self._interval = float(sync_interval_s)
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_APPEND, 0o644)
        except OSError as err:
            raise SinkError(f"{self.path}: cannot open for appending ({err.strerror})") from err
        try:
            _lock(fd, self.path)
            size = os.fstat(fd).st_size
            #: True when the file ended in a torn line (a crash mid-write), now terminated
            self.repaired_tail = size > 0 and os.pread(fd, 1, size - 1) != _NEWLINE
            if self.repaired_tail:
                os.write(fd, _NEWLINE)
                log.warning("%s: the last line was torn (a crash mid-write); it will be skipped",
                            self.path)
            #: the size when opened (after any repair): > 0 means this continues an old log
            self.initial_size = os.fstat(fd).st_size
        except BaseException:
            os.close(fd)
            raise
        self._f = os.fdopen(fd, "ab", buffering=buffer_bytes)
        self._lock = threading.Lock()
        self._dirty = False
        self._flushed = self.initial_size
        self._fsynced = self.initial_size
        self._error: OSError | None = None
        self._closed = False
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=f"sync-{self.path.name}", daemon=True)
        self._thread.start()

    @property
    def flushed_offset(self) -> int:
        """Bytes in the kernel (readable by another process): always whole lines."""
        return self._flushed

    def write(self, data: bytes) -> None:
        """Append ``data`` (whole lines, each ending in a newline)."""
        with self._lock:
            self._check()
            try:
                self._f.write(data)
            except OSError as err:
                self._error = err
                self._check()
            self._dirty = True

    def sync(self) -> int:
        """Flush and fsync now; the flushed offset."""
        with self._lock:
            self._check()
            if self._dirty:
                try:
                    self._f.flush()
                except OSError as err:
                    self._error = err
                    self._check()
                self._dirty = False
                self._flushed = self._f.tell()
            offset, fd = self._flushed, self._f.fileno()
        if offset > self._fsynced:  # outside the lock: writers go on while the disk works
            try:
                os.fsync(fd)
            except OSError as err:
                self._error = err
                raise SinkError(f"{self.path}: cannot fsync ({err.strerror})") from err
            self._fsynced = max(self._fsynced, offset)
        return offset

    def close(self) -> None:
        """Stop the sync thread, make everything durable and close the file (idempotent)."""
        with self._lock:
            if self._closed:
                return
        self._stop.set()
        self._thread.join()
        try:
            self.sync()
        finally:
            with self._lock:
                self._closed = True
                self._f.close()

    def _check(self) -> None:
        if self._closed:
            raise SinkError(f"{self.path}: the log is closed")
        if self._error is not None:
            raise SinkError(f"{self.path}: cannot write ({self._error.strerror or self._error}); "
                            "what was written before is in the file")

    def _run(self) -> None:
        while not self._stop.wait(self._interval):
            try:
                self.sync()
            except SinkError as err:  # reported again to the next writer
                log.error("%s", err)
                return


def _lock(fd: int, path: Path) -> None:
    if sys.platform == "win32":
        return
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError as err:
        raise SinkError(f"{path}: in use by another process (a second run logging to the same "
                        "file?); choose another path") from err


def tail_lines(path: str | os.PathLike[str], *, max_bytes: int = TAIL_BYTES) -> list[bytes]:
    """The complete lines among the last ``max_bytes`` of ``path``, last first ([] if none)."""
    p = Path(path)
    try:
        with p.open("rb") as f:
            size = f.seek(0, os.SEEK_END)
            start = max(0, size - max_bytes)
            f.seek(start)
            data = f.read()
    except FileNotFoundError:
        return []
    except OSError as err:
        raise SinkError(f"{p}: cannot read ({err.strerror})") from err
    lines = data.split(_NEWLINE)
    lines.pop()  # after the last newline: empty, or a torn line
    if start > 0 and lines:
        lines.pop(0)  # probably cut by the window
    return [line for line in reversed(lines) if line.strip()]


def head_line(path: str | os.PathLike[str], *, max_bytes: int = TAIL_BYTES) -> bytes:
    """The first line of ``path`` (at most ``max_bytes``; b'' for a missing file)."""
    p = Path(path)
    try:
        with p.open("rb") as f:
            return f.readline(max_bytes)
    except FileNotFoundError:
        return b""
    except OSError as err:
        raise SinkError(f"{p}: cannot read ({err.strerror})") from err
