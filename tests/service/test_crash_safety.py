"""SIGKILL a real process logging to run.xlsx at random moments: at most ~1 s of rows is lost.

A child process opens an .xlsx sink on the same path each time (so every trial after the
first is also a restart after a crash: session 2, 3, ...), writes detections at a known
rate and prints how many it has written after each frame.  The parent kills it with
SIGKILL at a seeded random moment, checks that the workbook on disk (from the child's
periodic rebuilds) is a complete one, recovers the workbook from the journal with the
``log recover`` command and counts the session's rows against the child's last count.
"""

from __future__ import annotations

import argparse
import os
import random
import signal
import subprocess
import sys
import textwrap
import time
from datetime import datetime
from pathlib import Path

import openpyxl
import pytest

from service.cli import log_cmds
from service.sinks import journal_path, open_sink

pytestmark = pytest.mark.skipif(not hasattr(signal, "SIGKILL"), reason="needs POSIX SIGKILL")

ROOT = Path(__file__).resolve().parents[2]
SEED = 20240605
TRIALS = 5
FPS = 50
PER_FRAME = 4
RATE = FPS * PER_FRAME  # detections a second
LOSS_BUDGET_S = 1.0
KILL_AFTER_S = (0.2, 1.8)  # after the child is ready
START_TIMEOUT_S = 30.0

CHILD = textwrap.dedent("""
    import sys, time
    import numpy as np
    from service.detections import Detections
    from service.sinks import SinkSettings, open_sink

    path, fps, per_frame = sys.argv[1], float(sys.argv[2]), int(sys.argv[3])
    # frequent rebuilds so that kills also land in the middle of one
    settings = SinkSettings(sync_interval_s=0.5, rebuild_interval_s=0.25, rebuild_budget=1.0)
    sink = open_sink(path, run_info={"config": {"child": True}}, settings=settings)
    print("ready", sink.session, flush=True)
    n = per_frame
    z = np.linspace(0.5, 2.0, n)
    written, seq, t0 = 0, 0, time.monotonic()
    while True:
        det = Detections(
            source="cam", sequence=seq, stamp_ns=1_700_000_000_000_000_000 + seq * 20_000_000,
            boxes=np.tile(np.array([[10, 20, 30, 40]], np.int32), (n, 1)),
            class_ids=np.zeros(n, np.int32), class_names=("banana",) * n,
            scores=np.full(n, 0.9, np.float32), centers=np.stack([z * 0, z * 0, z], 1),
            sizes=np.full((n, 3), 0.1), distances=z, depths=z, valid_depth=np.full(n, 0.8, np.float32),
            track_ids=np.arange(n, dtype=np.int64), states=("static",) * n, speeds=np.zeros(n),
            displacements=np.zeros(n))
        sink.write(det)
        written += n
        print(written, flush=True)
        seq += 1
        time.sleep(max(0.0, t0 + seq / fps - time.monotonic()))
""")


def session_rows(path: Path, session: int) -> int:
    """Rows of ``session`` over every Detections sheet (the workbook must open)."""
    wb = openpyxl.load_workbook(path, read_only=True)
    try:
        count = 0
        for ws in wb.worksheets:
            if ws.title.startswith("Detections"):
                rows = ws.iter_rows(min_row=2, values_only=True)
                count += sum(1 for r in rows if r[-1] == session)
        return count
    finally:
        wb.close()


def recover(journal: Path) -> None:
    parser = argparse.ArgumentParser(prog="rgbd-detect")
    log_cmds.register(parser.add_subparsers(dest="command"))
    args = parser.parse_args(["log", "recover", str(journal)])
    assert args.handler(args) == 0


def run_and_kill(script: Path, path: Path, delay_s: float) -> tuple[int, int]:
    """(session, detections the child reported written) after a SIGKILL ``delay_s`` in."""
    proc = subprocess.Popen([sys.executable, str(script), str(path), str(FPS), str(PER_FRAME)],
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert proc.stdout is not None
        first = proc.stdout.readline().split()
        assert first[:1] == ["ready"], proc.stderr.read() if proc.stderr else first
        time.sleep(delay_s)
    finally:
        os.kill(proc.pid, signal.SIGKILL)
        out, err = proc.communicate(timeout=START_TIMEOUT_S)
    assert proc.returncode == -signal.SIGKILL, err
    counts = [int(x) for x in out.split()]
    return int(first[1]), max(counts, default=0)


def test_sigkill_at_random_moments_loses_at_most_the_last_second(tmp_path: Path) -> None:
    rng = random.Random(SEED)
    script = tmp_path / "child.py"
    script.write_text(CHILD)
    path = tmp_path / "run.xlsx"
    losses = []
    for trial in range(1, TRIALS + 1):
        session, written = run_and_kill(script, path, rng.uniform(*KILL_AFTER_S))
        assert session == trial  # a restart on the same path continues the journal
        if path.exists():  # the child's last periodic rebuild: complete, never half-written
            openpyxl.load_workbook(path, read_only=True).close()
        recover(journal_path(path))
        rows = session_rows(path, session)
        assert rows <= written + PER_FRAME  # nothing invented (one frame may be unreported)
        assert written - rows <= RATE * LOSS_BUDGET_S, (trial, written, rows)
        losses.append(written - rows)
    print("lost detections per kill:", losses, f"(budget {RATE * LOSS_BUDGET_S:.0f})")
    with open_sink(path, run_info={}):  # a clean last session: cleans temps killed rebuilds left
        pass
    assert not list(tmp_path.glob(".run.xlsx.*.tmp"))
    wb = openpyxl.load_workbook(path, read_only=True)
    run = {(r[0], r[1]): (*r, None)[2] for r in wb["Run"].iter_rows(min_row=2, values_only=True)}
    wb.close()
    assert run["Log", "Sessions"] == TRIALS + 1
    assert all(str(run[f"Session {k}", "Ended (UTC)"]).startswith("not closed") for k in range(1, TRIALS + 1))
    assert isinstance(run[f"Session {TRIALS + 1}", "Ended (UTC)"], datetime)  # closed cleanly
