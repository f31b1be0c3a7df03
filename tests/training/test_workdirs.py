"""Work folders of killed runs are removed by the next run (training.workdirs)."""

from __future__ import annotations

import os
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

from training.build import build_dataset
from training.config import BuildConfig
from training.workdirs import remove_leftovers, work_dir


def dead_pid() -> int:
    """The id of a process that has ended."""
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
    return p.pid


def test_only_the_folders_of_ended_processes_go(tmp_path: Path) -> None:
    gone = tmp_path / f".crops.build-{dead_pid()}-abc123"
    mine = work_dir(tmp_path, "crops", "build")
    running = tmp_path / f".crops.build-{os.getppid()}-def456"  # this test's parent: alive
    unnamed = tmp_path / ".crops.build-xyz789"  # no process id (an older version's)
    other = tmp_path / f".other.build-{dead_pid()}-abc123"  # another output's
    for d in (gone, running, unnamed, other):
        d.mkdir()
    (gone / "half.png").write_bytes(b"x")
    assert mine.name.startswith(f".crops.build-{os.getpid()}-")
    assert remove_leftovers(tmp_path, "crops", "build") == [gone]
    assert not gone.exists() and all(d.is_dir() for d in (mine, running, unnamed, other))
    assert remove_leftovers(tmp_path / "missing", "crops", "build") == []


def test_a_build_after_a_killed_one_removes_its_folder(tmp_path: Path,
                                                       shapes_dir: Callable[..., Path]) -> None:
    raw = shapes_dir("raw", per_class=3, side=120)
    left = tmp_path / f".crops.build-{dead_pid()}-k1ll3d"
    (left / "circle").mkdir(parents=True)
    report = build_dataset([raw], tmp_path / "crops", config=BuildConfig(size=64), progress=False)
    assert report.leftovers == (left,) and not left.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["crops", "raw"]  # no work folder left
