"""Saving what a log's file would not keep: new files beside it or elsewhere, a deleted
file's content copied out through the descriptor still open on it, and the log's lock."""

from __future__ import annotations

import contextlib
import os
import sys
import time
from collections.abc import Callable
from pathlib import Path

from service.sinks.base import SinkError

if sys.platform != "win32":
    import fcntl

__all__ = ["REOPENED_TAG", "RESCUE_TAG", "lock_file", "names_file", "rescue_path", "restore_copy",
           "write_new"]

#: the name part of a piece of a log the disk would not take (saved at close)
RESCUE_TAG = "unsaved"
#: the name part of a log restored beside its path (the path was taken by another file)
REOPENED_TAG = "reopened"
#: bytes copied at a time when a deleted file is restored
COPY_BYTES = 1 << 20
#: attempts at a free name for a rescue file before giving up on a folder
RESCUE_NAMES = 100


def rescue_path(path: Path, folder: Path, *, tag: str = RESCUE_TAG) -> Path:
    """A new name in ``folder`` for a piece of ``path``: ``run.unsaved-<UTC time>.xlsx.journal.jsonl``."""
    stem, dot, rest = path.name.partition(".")
    stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime())
    return folder / f"{stem}.{tag}-{stamp}{dot}{rest}"


def names_file(path: Path, fd: int) -> bool:
    """Whether ``path`` is the file open as ``fd``."""
    try:
        st = os.stat(path)
    except OSError:
        return False
    mine = os.fstat(fd)
    return (st.st_dev, st.st_ino) == (mine.st_dev, mine.st_ino)


def restore_copy(src: int, size: int, target: Path) -> int:
    """The first ``size`` bytes of ``src`` copied to a new file ``target`` (created, locked and
    fsynced), open for appending: its descriptor."""

    def copy(fd: int) -> None:
        lock_file(fd, target)
        pos = 0
        while pos < size:
            chunk = os.pread(src, min(COPY_BYTES, size - pos), pos)
            if not chunk:
                raise OSError(0, f"the old file ended at {pos} of {size} bytes")
            _write_all(fd, chunk)
            pos += len(chunk)

    target.parent.mkdir(parents=True, exist_ok=True)
    return _new_file(target, os.O_RDWR | os.O_APPEND, copy)


def write_new(target: Path, data: bytes) -> Path:
    """``data`` to a new file (``-2``, ``-3``... added to a taken name), fsynced; its path."""
    stem, dot, rest = target.name.partition(".")
    for k in range(1, RESCUE_NAMES + 1):
        candidate = target if k == 1 else target.with_name(f"{stem}-{k}{dot}{rest}")
        try:
            fd = _new_file(candidate, os.O_WRONLY, lambda fd: _write_all(fd, data))
        except FileExistsError:
            continue
        os.close(fd)
        return candidate
    raise FileExistsError(f"{RESCUE_NAMES} names taken")


def _new_file(target: Path, flags: int, fill: Callable[[int], None]) -> int:
    """A new file ``target`` filled by ``fill(fd)`` and fsynced: its descriptor (the file is
    removed again if filling fails)."""
    fd = os.open(target, flags | os.O_CREAT | os.O_EXCL, 0o644)
    try:
        fill(fd)
        os.fsync(fd)
    except BaseException:
        os.close(fd)
        with contextlib.suppress(OSError):
            os.unlink(target)
        raise
    return fd


def _write_all(fd: int, data: bytes) -> None:
    view = memoryview(data)
    while view:
        view = view[os.write(fd, view):]


def lock_file(fd: int, path: Path) -> None:
    """An exclusive lock on the log (POSIX): two processes never interleave one."""
    if sys.platform == "win32":
        return
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError as err:
        raise SinkError(f"{path}: in use by another process (a second run logging to the same "
                        "file?); choose another path") from err
