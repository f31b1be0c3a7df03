"""Temporary work folders beside an output, named after the process that made them.

``dataset build`` and ``dataset capture`` write into a hidden folder beside their output and
swap it in at the end, so a failed run leaves the old output whole.  A run killed outright
(SIGKILL, power loss) cannot clean up after itself; its folder carries its process id, so the
next run in the same place removes the folders of processes that are gone.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path

__all__ = ["remove_leftovers", "work_dir"]


def _name_prefix(stem: str, kind: str) -> str:
    return f".{stem}.{kind}-"


def work_dir(parent: Path, stem: str, kind: str) -> Path:
    """A new hidden folder ``parent/.STEM.KIND-PID-XXXX`` (mkdtemp: private, unique)."""
    return Path(tempfile.mkdtemp(prefix=f"{_name_prefix(stem, kind)}{os.getpid()}-", dir=parent))


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's process: alive
        return True
    return True


def remove_leftovers(parent: Path, stem: str, kind: str) -> list[Path]:
    """Remove the work folders ``parent/.STEM.KIND-PID-*`` whose process is gone; returns them.
    Folders of running processes (another build at the same time) and folders without a
    process id in their name are left alone."""
    if not parent.is_dir():
        return []
    removed = []
    prefix = _name_prefix(stem, kind)
    for d in sorted(parent.iterdir()):
        if not (d.name.startswith(prefix) and d.is_dir()):
            continue
        pid, _, _ = d.name[len(prefix):].partition("-")  # PID-<mkdtemp suffix>
        if not pid.isdigit() or int(pid) == os.getpid() or _alive(int(pid)):
            continue
        shutil.rmtree(d, ignore_errors=True)
        if not d.exists():
            removed.append(d)
    return removed
