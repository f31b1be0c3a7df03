"""A real ``rgbd-detect serve`` process on 127.0.0.1 (multicast off) and a client session."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import threading
import uuid
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest
import zenoh

from service.net.client import open_session
from service.net.config import ZenohSettings

ROOT = Path(__file__).resolve().parents[2]
START_TIMEOUT_S = 60.0  # a cold start loads onnxruntime and the model


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@dataclass
class Collector:
    """Samples by key, with an event per arrival so tests wait on events, not sleeps."""

    samples: list[tuple[str, bytes]] = field(default_factory=list)
    cond: threading.Condition = field(default_factory=threading.Condition)

    def __call__(self, sample: zenoh.Sample) -> None:
        with self.cond:
            self.samples.append((str(sample.key_expr), sample.payload.to_bytes()))
            self.cond.notify_all()

    def wait(self, n: int, timeout: float = 30.0) -> list[tuple[str, bytes]]:
        with self.cond:
            self.cond.wait_for(lambda: len(self.samples) >= n, timeout=timeout)
            return list(self.samples)


@dataclass
class Answered:
    """Sequence numbers of the detections received (a ``subscribe_detections`` callback)."""

    sequences: list[int] = field(default_factory=list)
    cond: threading.Condition = field(default_factory=threading.Condition)

    def __call__(self, det: Any, _extras: object) -> None:
        with self.cond:
            self.sequences.append(det.sequence)
            self.cond.notify_all()

    def wait_for(self, sequence: int, timeout: float = 30.0) -> bool:
        with self.cond:
            return self.cond.wait_for(lambda: sequence in self.sequences, timeout=timeout)


@dataclass
class Served:
    proc: subprocess.Popen[str]
    endpoint: str
    prefix: str
    instance: str
    session: zenoh.Session

    def stop(self) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
        return self.proc.wait(timeout=30)


def start_service(prefix: str, *, instance: str, extra: list[str] | None = None,
                  service_toml: str = "") -> tuple[subprocess.Popen[str], str]:
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    cfg = Path(os.environ.get("TMPDIR", "/tmp")) / f"rgbd-svc-{instance}.toml"
    cfg.write_text(f'[service]\ninstance = "{instance}"\n{service_toml}')
    cmd = [sys.executable, "-m", "service", "serve", "--listen", endpoint, "--no-multicast",
           "--prefix", prefix, "--config", str(cfg), *(extra or [])]
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True)
    return proc, endpoint


def wait_alive(session: zenoh.Session, prefix: str, instance: str, proc: subprocess.Popen[str]) -> None:
    """Wait for the instance's liveliness token (an event, not a sleep)."""
    seen = threading.Event()
    key = f"{prefix}/@service/{instance}"

    def on_token(sample: zenoh.Sample) -> None:
        if str(sample.key_expr) == key and sample.kind == zenoh.SampleKind.PUT:
            seen.set()

    sub = session.liveliness().declare_subscriber(key, on_token, history=True)
    try:
        if not seen.wait(START_TIMEOUT_S):
            out = proc.stdout.read() if proc.poll() is not None and proc.stdout else ""
            raise RuntimeError(f"service {instance} did not come up: {out}")
    finally:
        sub.undeclare()  # type: ignore[no-untyped-call]


@pytest.fixture(scope="module")
def served() -> Iterator[Served]:
    prefix = f"t{uuid.uuid4().hex[:8]}"
    instance = "svc-a"
    # the shipped model that knows the generated scenes' objects, so classes can be checked
    proc, endpoint = start_service(prefix, instance=instance, extra=["--model", "tabletop"])
    with open_session(ZenohSettings(mode="peer", connect=(endpoint,), multicast=False)) as session:
        s = Served(proc, endpoint, prefix, instance, session)
        try:
            wait_alive(session, prefix, instance, proc)
            yield s
        finally:
            s.stop()


def payload_of(obj: Any) -> bytes:
    return bytes(obj)


class Clock:
    """A settable clock for code that takes ``clock=`` (seconds; starts at 1000)."""

    def __init__(self) -> None:
        self.t = 1000.0

    def __call__(self) -> float:
        return self.t
