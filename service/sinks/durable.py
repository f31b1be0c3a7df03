"""An append-only file that a background thread makes durable at least every interval.

Writers append whole lines under a lock into a user-space backlog (cheap: a memory copy);
every ``sync_interval_s`` a daemon thread writes the backlog to the kernel (what survives
SIGKILL) and then ``fsync``s it (what survives a power cut), the fsync outside the lock so
writers never wait for the disk.  So whatever was written more than one interval (plus one
fsync) ago is on disk even if no further write ever arrives.

**A failing file** (a full disk, a quota, an I/O error) never raises to writers: its lines
stay in the backlog (at most ``backlog_bytes``; later lines are dropped and counted), the
failure is logged once, and the sync thread retries every interval.  Only bytes the kernel
took leave the backlog, so when the disk takes writes again the file continues exactly where
it stopped (a partial write tears nothing) and nothing already in it is touched.  ``close``
with a backlog it still cannot write saves it, ``preamble`` first so the piece reads on its
own, to a new file beside the log, else in the temp folder, and reports the path; it raises
only when no copy could be saved.  :meth:`DurableAppender.health` tells how the file is doing.

**A deleted file** (or one moved or replaced: the path no longer names the file we hold) is
noticed at the next sync: its content, still readable through our descriptor, is copied to a
new file at the path (beside it, ``<name>.reopened-<time>...``, when the path is taken by
another file), counted as a failure, noted, and appending goes on there, so nothing is lost.
The copy runs under the writers' lock (about 1 s per GB).  If it cannot be made, the failure
is retried every sync, and ``close`` saves the whole content as above.

Opening takes an exclusive ``flock`` (POSIX) so two processes never interleave one log,
and terminates a torn last line left by a crash with a newline, so new lines never glue
onto the fragment (readers then skip the fragment as one unreadable line).
"""

from __future__ import annotations

import contextlib
import logging
import os
import tempfile
import threading
from pathlib import Path

from segmentation.core.errors import ValidationError, describe
from service.sinks.base import SinkError, SinkHealth
from service.sinks.salvage import (
    REOPENED_TAG,
    lock_file,
    names_file,
    rescue_path,
    restore_copy,
    write_new,
)

__all__ = ["BACKLOG_BYTES", "BUFFER_BYTES", "DurableAppender", "head_line", "tail_lines"]

log = logging.getLogger("rgbd_detect.sinks")

#: lines are handed to the kernel once this much waits (else by the sync thread)
BUFFER_BYTES = 1 << 20
#: default most bytes held while the file fails (SinkSettings.backlog_mb)
BACKLOG_BYTES = 64 << 20
#: bytes read from the end of a file to find its last complete lines
TAIL_BYTES = 1 << 16
_NEWLINE = b"\n"


def _write(fd: int, data: bytearray) -> int:
    """The one call that appends to the log (a seam for tests: a disk that fills and frees)."""
    return os.write(fd, data)


class DurableAppender:
    """Append-only lines with a background write + fsync every ``sync_interval_s``."""

    def __init__(self, path: str | os.PathLike[str], *, sync_interval_s: float,
                 buffer_bytes: int = BUFFER_BYTES, backlog_bytes: int = BACKLOG_BYTES,
                 preamble: bytes = b"") -> None:
        if not (isinstance(sync_interval_s, (int, float)) and sync_interval_s > 0):
            raise ValidationError("sync_interval_s", describe(sync_interval_s), "seconds > 0")
        self.path = Path(path)
        #: what a piece of this log saved on its own must start with (a header line)
        self.preamble = preamble
        self._interval = float(sync_interval_s)
        self._buffer_bytes = buffer_bytes
        self._backlog_max = backlog_bytes
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_APPEND, 0o644)
        except OSError as err:
            raise SinkError(f"{self.path}: cannot open for appending ({err.strerror})") from err
        try:
            lock_file(fd, self.path)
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
        self._fd = fd
        self._lock = threading.Lock()
        self._sync_lock = threading.Lock()  # one sync at a time: a restore swaps the descriptor
        self._backlog = bytearray()
        self._line_head = b""  # the start of a line the kernel took only part of
        self._flushed = self.initial_size
        self._fsynced = self.initial_size
        self._failure: OSError | None = None
        self._last_error = ""
        self._failures = self._episodes = self._episode_failures = self._dropped = 0
        self._notes: list[str] = []
        #: where close saved lines the log's file would not take (None: nothing to save)
        self.saved_to: Path | None = None
        self._closed = False
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=f"sync-{self.path.name}", daemon=True)
        self._thread.start()

    @property
    def flushed_offset(self) -> int:
        """Bytes of whole lines in the kernel (readable by another process)."""
        return self._flushed - len(self._line_head)

    def write(self, data: bytes) -> None:
        """Append ``data`` (whole lines, each ending in a newline); never waits for a failing disk."""
        with self._lock:
            self._check_open()
            if self._failure is not None and len(self._backlog) + len(data) > self._backlog_max:
                self._drop(data)
                return
            self._backlog += data
            if self._failure is None and len(self._backlog) >= self._buffer_bytes:
                self._drain()

    def sync(self) -> int:
        """Write what waits and fsync now; the flushed offset.  Raises SinkError while the
        file fails (what waits stays in memory and is retried)."""
        with self._sync_lock:
            with self._lock:
                self._check_open()
                ok = self._follow_path()
                ok = self._drain() and ok
                offset, fd = self._flushed, self._fd
            if ok and offset > self._fsynced:  # outside the lock: writers go on while the disk works
                try:
                    os.fsync(fd)
                    self._fsynced = max(self._fsynced, offset)
                except OSError as err:
                    ok = False
                    with self._lock:
                        self._fail(err)
            with self._lock:
                if ok and self._failure is not None:
                    self._recover()
                if self._failure is not None:
                    raise SinkError(self._failing_text())
                return self.flushed_offset

    def close(self, *, save_backlog: bool = True) -> None:
        """Stop the sync thread, make everything durable and close the file (idempotent).

        Lines the file still does not take are saved elsewhere (``saved_to``) unless
        ``save_backlog`` is False; SinkError if no copy could be saved."""
        with self._lock:
            if self._closed:
                return
        self._stop.set()
        self._thread.join()
        try:
            self.sync()
        except SinkError:
            if save_backlog:
                self._save_backlog()
        finally:
            with self._lock:
                self._closed = True
                os.close(self._fd)

    def health(self) -> SinkHealth:
        """How the file is doing now."""
        with self._lock:
            return SinkHealth(path=str(self.path), failing=self._failure is not None,
                              last_error=self._last_error, failures=self._failures,
                              episodes=self._episodes, backlog_bytes=len(self._backlog),
                              rows_dropped=self._dropped, notes=tuple(self._notes))

    # ------------------------------------------------------------------ under the lock
    def _check_open(self) -> None:
        if self._closed:
            raise SinkError(f"{self.path}: the log is closed")

    def _follow_path(self) -> bool:
        """Whether the path names our file, after restoring it there if it was deleted, moved
        or replaced (False: it could not be, counted as a failure and retried)."""
        if names_file(self.path, self._fd):
            return True
        how = "deleted" if os.fstat(self._fd).st_nlink == 0 else "moved or replaced"
        taken = os.path.lexists(self.path)
        target = rescue_path(self.path, self.path.parent, tag=REOPENED_TAG) if taken else self.path
        try:
            fd = restore_copy(self._fd, self._flushed, target)
        except OSError as err:
            self._fail(OSError(err.errno, f"the file was {how} and could not be restored at "
                                          f"{target}: {err.strerror or err}"))
            return False
        old, self.path = self.path, target
        os.close(self._fd)
        self._fd = fd
        self._failures += 1
        self._last_error = f"the file was {how} while logging; restored at {target}"
        note = (f"{old} was {how} while logging: its {self._flushed} bytes were restored to "
                f"{target}, and logging goes on there")
        self._notes.append(note)
        log.error("%s", note)
        return True

    def _drain(self) -> bool:
        """Hand the backlog to the kernel; False when the file failed (the rest waits)."""
        while self._backlog:
            try:
                n = _write(self._fd, self._backlog)
                if n <= 0:
                    raise OSError(0, "the file took no bytes")
            except OSError as err:
                self._fail(err)
                return False
            cut = self._backlog.rfind(_NEWLINE, 0, n)
            taken = bytes(self._backlog[cut + 1:n])
            self._line_head = taken if cut >= 0 else self._line_head + taken
            del self._backlog[:n]
            self._flushed += n
        return True

    def _fail(self, err: OSError) -> None:
        self._failures += 1
        self._episode_failures += 1
        self._last_error = f"cannot write ({err.strerror or err})"
        if self._failure is None:
            self._episodes += 1
            self._episode_failures = 1
            log.error("%s: %s; detection goes on, new lines wait in memory (up to %d bytes) and "
                      "are retried every %g s", self.path, self._last_error, self._backlog_max,
                      self._interval)
        self._failure = err

    def _recover(self) -> None:
        log.warning("%s: writable again after %d failed attempt(s); every waiting line is in "
                    "the file%s", self.path, self._episode_failures,
                    f" ({self._dropped} dropped in all: the backlog was full)" if self._dropped else "")
        self._failure = None

    def _drop(self, data: bytes) -> None:
        first = not self._dropped
        self._dropped += data.count(_NEWLINE)
        if first:
            log.error("%s: %d bytes wait for the disk, the backlog's limit; new lines are dropped "
                      "(counted) until it takes writes again", self.path, len(self._backlog))

    def _failing_text(self) -> str:
        return (f"{self.path}: {self._last_error}; {len(self._backlog)} bytes wait in memory and are "
                "retried; what was written before is in the file")

    def _save_backlog(self) -> None:
        """The backlog (from the start of its first line; all of the file if the path no
        longer names it) to a new file: beside the log, else in the temp folder."""
        if names_file(self.path, self._fd):
            whole_file = self._flushed == len(self._line_head)  # nothing of it reached the file
            data = (b"" if whole_file else self.preamble) + self._line_head + self._backlog
        else:  # deleted and not restored: what only our descriptor still reads goes too
            data = os.pread(self._fd, self._flushed, 0) + self._backlog
        lines = data.count(_NEWLINE)
        tried = []
        for folder in (self.path.parent, Path(tempfile.gettempdir())):
            try:
                saved = write_new(rescue_path(self.path, folder), data)
            except OSError as err:
                tried.append(f"{folder} ({err.strerror or err})")
                continue
            self.saved_to = saved
            note = (f"{len(data)} bytes ({lines} lines) that {self.path} would not take "
                    f"({self._last_error}) were saved to {saved}")
            self._notes.append(note)
            log.warning("%s", note)
            self._backlog.clear()
            return
        raise SinkError(f"{self.path}: {len(self._backlog)} bytes ({lines} lines) could not be "
                        f"written ({self._last_error}) nor saved to {', '.join(tried)}: they are lost")

    def _run(self) -> None:
        while not self._stop.wait(self._interval):
            with contextlib.suppress(SinkError):  # logged once when it started; retried
                self.sync()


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
