"""Freed frame-sized blocks are kept for reuse (glibc), measured in a real service's page faults."""

from __future__ import annotations

import platform
import signal
import threading
import uuid
from pathlib import Path

import pytest

from segmentation.core.errors import ConfigError
from segmentation.frame import Frame
from segmentation.synthetic import SceneConfig, generate_scene
from service.allocator import MAX_KEEP_MB, Releaser, keep_freed_blocks, release_freed
from service.memory_guard import resident_mb
from service.net.client import open_session, publish_frame, subscribe_detections
from service.net.config import ServiceSettings, ZenohSettings
from tests.service.conftest import start_service, wait_alive

_FRAMES = 40


def _service_faults_per_frame(keep_mb: int, frames: list[Frame]) -> float:
    """Minor page faults per frame of a real ``serve`` process answering ``frames``."""
    prefix, instance = f"a{uuid.uuid4().hex[:8]}", f"alloc-{keep_mb}"
    proc, endpoint = start_service(prefix, instance=instance,
                                   service_toml=f"keep_freed_mb = {keep_mb}\n")
    got = threading.Semaphore(0)
    try:
        with open_session(ZenohSettings(mode="peer", connect=(endpoint,), multicast=False)) as s:
            wait_alive(s, prefix, instance, proc)
            sub = subscribe_detections(s, lambda _d, _e: got.release(), prefix=prefix)
            try:
                counted = 0
                for k in range(_FRAMES + 10):  # one at a time; the first 10 warm up
                    if k == 10:
                        f0 = _minor_faults(proc.pid)
                    f = frames[k % len(frames)]
                    publish_frame(s, Frame(f.color, f.depth, f.intrinsics, f.channel_order, k, k,
                                           "cam"), prefix=prefix)
                    assert got.acquire(timeout=30), f"no answer to frame {k}"
                    counted += k >= 10
                return (_minor_faults(proc.pid) - f0) / counted
            finally:
                sub.undeclare()
    finally:
        proc.send_signal(signal.SIGTERM)
        proc.wait(timeout=30)


def _minor_faults(pid: int) -> int:
    return int(Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[7])


@pytest.mark.skipif(platform.system() != "Linux" or platform.libc_ver()[0] != "glibc",
                    reason="mallopt is glibc's")
def test_kept_blocks_spare_the_service_fresh_pages_every_frame() -> None:
    frames = [generate_scene(SceneConfig(n_objects=(4, 8)), seed=200 + i)[0] for i in range(4)]
    default = _service_faults_per_frame(0, frames)
    kept = _service_faults_per_frame(MAX_KEEP_MB, frames)
    # measured on glibc 2.36: ~1,200-1,500 fresh pages (5-6 MB) a 640x480 frame with its
    # defaults, ~1 kept alone, 44 once in the full suite (other threads' allocations); a C
    # library that faults less by itself must still not beat the kept setting
    assert kept < 100, f"{kept:.0f} fresh pages a frame kept (defaults: {default:.0f})"
    assert kept <= default, (kept, default)


def test_zero_keeps_the_defaults_and_bad_values_are_named() -> None:
    assert keep_freed_blocks(0) is False
    with pytest.raises(ValueError, match=r"keep_mb: got 33; accepted: an integer 0 to 32"):
        keep_freed_blocks(33)
    with pytest.raises(ValueError, match=r"keep_mb: got True"):
        keep_freed_blocks(True)


def test_service_setting_is_validated() -> None:
    assert ServiceSettings().keep_freed_mb == MAX_KEEP_MB
    with pytest.raises(ConfigError, match=r"service.keep_freed_mb: got -1; accepted: an integer 0 to 32"):
        ServiceSettings(keep_freed_mb=-1)


def test_the_releaser_shrinks_back_after_growth_only() -> None:
    rss = [200.0]
    calls: list[int] = []

    def release() -> bool:
        calls.append(1)
        rss[0] = 230.0  # what the kernel got back
        return True

    r = Releaser(growth_mb=64, read=lambda: rss[0], release=release)
    for level in (210.0, 250.0, 263.0):  # a steady stream's ups and downs: no release
        rss[0] = level
        assert not r.maybe_release()
    rss[0] = 270.0  # 70 MB above the base (200): a burst
    assert r.maybe_release() and calls == [1] and r.releases == 1
    rss[0] = 280.0  # 50 MB above the new base (230)
    assert not r.maybe_release()
    assert not Releaser(growth_mb=0, read=lambda: 1e6, release=release).maybe_release()
    assert not Releaser(growth_mb=64, read=lambda: None, release=release).maybe_release()
    assert calls == [1]


def test_release_freed_runs_on_this_c_library() -> None:
    before = resident_mb()
    assert isinstance(release_freed(), bool)  # glibc here: malloc_trim exists and returns
    after = resident_mb()
    assert before is not None and after is not None and after <= before + 1.0
