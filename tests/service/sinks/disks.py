"""Test doubles of disks for the log sinks: one that fills up and frees again (issue 18).

Mounting a small tmpfs needs root, so tests stand in for the kernel's write instead: the
double replaces ``service.sinks.durable._write`` (the one call that appends to a log) and
takes ``room`` more bytes, the last write of them partial as a real full disk gives, then
raises ENOSPC until :meth:`FillingDisk.free`.  Everything else (open, fsync, rename, the
rescue files) is the real filesystem.
"""

from __future__ import annotations

import errno
import os

import pytest

from service.sinks import durable


class FillingDisk:
    """``os.write`` of a disk with ``room`` bytes left (None: unlimited)."""

    def __init__(self, monkeypatch: pytest.MonkeyPatch, *, room: int | None = None) -> None:
        self.room = room
        self.refused = 0
        monkeypatch.setattr(durable, "_write", self)

    def __call__(self, fd: int, data: bytearray) -> int:
        if self.room is None:
            return os.write(fd, data)
        if self.room == 0:
            self.refused += 1
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        n = os.write(fd, bytes(data[: self.room]))
        self.room -= n
        return n

    def fill(self, room: int = 0) -> None:
        """Leave only ``room`` bytes."""
        self.room = room

    def free(self) -> None:
        """Space came back."""
        self.room = None
