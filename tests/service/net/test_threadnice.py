"""Zenoh's receiving threads at a higher nice value (service/net/threadnice.py)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
from collections.abc import Iterator
from pathlib import Path

import pytest

from segmentation.core.errors import ConfigError
from service.net.client import open_session
from service.net.config import ServiceSettings, ZenohSettings
from service.net.threadnice import TransportNice, renice_threads
from tests.service.conftest import free_port
from tests.service.net.serve_process import serving

pytestmark = pytest.mark.skipif(not Path("/proc/self/task").is_dir(), reason="Linux /proc only")


def _named_thread(name: str, ready: threading.Event, done: threading.Event, tids: list[int]) -> None:
    tid = threading.get_native_id()
    Path(f"/proc/self/task/{tid}/comm").write_text(name)  # the OS name, as Zenoh's threads have
    tids.append(tid)
    ready.set()
    done.wait()


@pytest.fixture
def threads() -> Iterator[dict[str, int]]:
    """Two live threads named 'rx-test' and 'worker-x': {name: native id}."""
    done = threading.Event()
    out: dict[str, int] = {}
    started = []
    for name in ("rx-test", "worker-x"):
        ready, tids = threading.Event(), []
        t = threading.Thread(target=_named_thread, args=(name, ready, done, tids), daemon=True)
        t.start()
        ready.wait(5)
        out[name] = tids[0]
        started.append(t)
    yield out
    done.set()
    for t in started:
        t.join()


def test_only_named_threads_are_reniced(threads: dict[str, int]) -> None:
    assert renice_threads(5, prefixes=("rx-",)) == ["rx-test"]
    assert os.getpriority(os.PRIO_PROCESS, threads["rx-test"]) == 5
    assert os.getpriority(os.PRIO_PROCESS, threads["worker-x"]) == 0
    assert os.getpriority(os.PRIO_PROCESS, threading.get_native_id()) == 0
    assert renice_threads(5, prefixes=("rx-",)) == []  # already there: nothing changed
    assert renice_threads(3, prefixes=("rx-",)) == []  # never made less nice


def test_no_proc_does_nothing(tmp_path: Path) -> None:
    assert renice_threads(5, tasks=tmp_path / "missing") == []


def test_zero_starts_no_watcher() -> None:
    nice = TransportNice(0).start()
    assert nice._thread is None
    nice.stop()


_CHILD = """
import json, os, time
from pathlib import Path
import zenoh
from service.net.client import open_session
from service.net.config import ZenohSettings
from service.net.threadnice import TransportNice
port = int(os.environ["PORT"])
listen = open_session(ZenohSettings(mode="peer", listen=(f"tcp/127.0.0.1:{port}",), multicast=False))
nice = TransportNice(7, every_s=0.1).start()
talk = open_session(ZenohSettings(mode="peer", connect=(f"tcp/127.0.0.1:{port}",), multicast=False))
got = []
listen.declare_subscriber("t/**", lambda s: got.append(1))
for _ in range(50):
    talk.put("t/x", b"x" * 100_000)
    time.sleep(0.02)
time.sleep(0.5)
out = {}
for task in Path("/proc/self/task").iterdir():
    name = (task / "comm").read_text().strip()
    out.setdefault(name.split("-")[0], set()).add(os.getpriority(os.PRIO_PROCESS, int(task.name)))
nice.stop()
talk.close()
listen.close()
print(json.dumps({"received": len(got), "nice": {k: sorted(v) for k, v in out.items()}}))
"""


def test_real_zenoh_receiving_threads_are_reniced() -> None:
    """Zenoh's own runtime threads, named as threadnice expects, end at nice 7 (tx not)."""
    env = {**os.environ, "PORT": str(free_port())}
    done = subprocess.run([sys.executable, "-c", _CHILD], capture_output=True, text=True,
                          timeout=60, env=env, cwd=Path(__file__).resolve().parents[3])
    assert done.returncode == 0, done.stderr[-2000:]
    seen = json.loads(done.stdout.strip().splitlines()[-1])
    assert seen["received"] > 0
    nice = seen["nice"]
    assert nice["rx"] == [7], nice  # Zenoh names them so: the match is real
    assert nice["python"][0] == 0, nice
    if os.geteuid() == 0:  # set back to the process's own value (lowering needs the right to)
        assert nice["tx"] == [0], nice


def test_setting_is_checked() -> None:
    assert ServiceSettings().transport_nice == 10
    with pytest.raises(ConfigError, match=r"service.transport_nice: got 20; accepted: an integer 0 to 19"):
        ServiceSettings(transport_nice=20)
    with pytest.raises(ConfigError, match=r"service.transport_nice: got True"):
        ServiceSettings(transport_nice=True)


def _thread_nice(pid: int) -> dict[str, set[int]]:
    """Nice values of ``pid``'s threads by the name's first part ('rx', 'tx', 'python', ...)."""
    out: dict[str, set[int]] = {}
    for task in Path(f"/proc/{pid}/task").iterdir():
        try:
            name = (task / "comm").read_text().strip()
            out.setdefault(name.split("-")[0], set()).add(os.getpriority(os.PRIO_PROCESS, int(task.name)))
        except OSError:
            continue  # the thread ended meanwhile
    return out


def test_serve_runs_zenoh_receiving_threads_nicer() -> None:
    """``serve`` (which owns its process) applies ``service.transport_nice``: once a camera
    has connected, Zenoh's rx threads in it run at nice 10, its Python threads at 0."""
    import time

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with serving(["--listen", endpoint, "--no-multicast"]) as proc, \
            open_session(ZenohSettings(mode="peer", connect=(endpoint,), multicast=False)) as cam:
        nice: dict[str, set[int]] = {}
        deadline = time.monotonic() + 10.0
        while time.monotonic() < deadline:  # the watcher looks every second
            cam.put("rgbd/cam1/frame", b"junk")
            nice = _thread_nice(proc.pid)
            if nice.get("rx") == {10}:
                break
            time.sleep(0.2)
        assert nice.get("rx") == {10}, nice
        assert 0 in nice["python"], nice


def test_forbidden_renice_leaves_serving_alone(threads: dict[str, int], monkeypatch: pytest.MonkeyPatch,
                                               caplog: pytest.LogCaptureFixture) -> None:
    """Where setpriority is refused (a sandbox), start neither raises nor keeps trying."""
    def refuse(*_: object) -> None:
        raise PermissionError(1, "Operation not permitted")

    monkeypatch.setattr(os, "setpriority", refuse)
    nice = TransportNice(5, every_s=0.05).start()
    nice.stop()
    assert "service.transport_nice = 5 not applied: [Errno 1] Operation not permitted" in caplog.text
    assert caplog.text.count("not applied") == 1
    assert os.getpriority(os.PRIO_PROCESS, threads["rx-test"]) == 0
