"""A real ``rgbd-detect serve`` subprocess for the network tests, up once it says it is
serving (read from its output, not slept for), stopped with SIGTERM."""

from __future__ import annotations

import signal
import subprocess
import sys
import threading
from collections.abc import Iterator
from contextlib import contextmanager

from tests.service.conftest import ROOT

__all__ = ["START_TIMEOUT_S", "serving"]

START_TIMEOUT_S = 60.0
"""A cold start loads onnxruntime and the model; longer tolerates a loaded machine."""


@contextmanager
def serving(flags: list[str]) -> Iterator[subprocess.Popen[str]]:
    """``serve`` with ``flags`` (one worker), once it printed its ``serving ...`` line."""
    cmd = [sys.executable, "-m", "service", "serve", "--workers", "1", *flags]
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True)
    up, lines = threading.Event(), []

    def read() -> None:  # drains the pipe for the whole run, so serve never blocks on it
        assert proc.stdout is not None
        for line in proc.stdout:
            lines.append(line)
            if line.startswith("serving "):
                up.set()

    threading.Thread(target=read, daemon=True).start()
    try:
        if not up.wait(START_TIMEOUT_S):
            raise RuntimeError(f"serve {' '.join(flags)} did not come up:\n" + "".join(lines))
        yield proc
    finally:
        proc.send_signal(signal.SIGTERM)
        proc.wait(timeout=30)
