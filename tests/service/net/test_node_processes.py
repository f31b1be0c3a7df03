"""service.worker_processes over real Zenoh on 127.0.0.1 (multicast off): frames answered as with
threads, a bad frame refused the same way, a killed worker process replaced."""

from __future__ import annotations

import os
import signal
from contextlib import AbstractContextManager
from pathlib import Path

import numpy as np

from models.classifier import ClassifierSettings
from segmentation.frame import Frame
from segmentation.synthetic import SceneConfig, generate_scene
from service.detections import Detections
from service.net.client import publish_frame
from service.net.wire import encode_frame
from service.pipeline import PipelineSettings
from tests.service.net.test_node_limits import Linked, errors_of, linked_service

PIPELINE = PipelineSettings(classifier=ClassifierSettings(model="tabletop"))


def linked(tmp_path: Path, processes: int) -> AbstractContextManager[Linked]:
    return linked_service(tmp_path, pipeline=PIPELINE, worker_processes=processes)


def scene_frames(n: int) -> list[Frame]:
    out = []
    for k in range(n):  # two views, each twice: the prior is reused, then searched again
        f = generate_scene(SceneConfig(n_objects=(5, 8)), seed=40 + k // 2)[0]
        out.append(Frame(f.color, f.depth, f.intrinsics, f.channel_order, k * 33_000_000, k, "cam"))
    return out


def answers(link: Linked, frames: list[Frame]) -> list[Detections]:
    """Each frame published once its predecessor was answered: the same tracker history."""
    for i, f in enumerate(frames):
        publish_frame(link.client, f, prefix=link.prefix)
        with link.inbox.cond:
            assert link.inbox.cond.wait_for(lambda i=i: len(link.inbox.dets) > i, 60), f"frame {i}"
    return list(link.inbox.dets)


def bad_frame_error(link: Linked) -> dict[str, object]:
    """A header that holds (so it reaches a worker) and a negative depth the decoder refuses."""
    message = bytearray(encode_frame(scene_frames(1)[0], depth_encoding="32FC1"))
    message[-4:] = np.float32(-1.0).tobytes()  # the last pixel's depth
    link.client.put(f"{link.prefix}/junk/frame", bytes(message))
    (err,) = errors_of(link.inbox, "junk")
    return {k: v for k, v in err.items() if k != "stamp_ns"}


def test_processes_answer_as_threads_do_and_refuse_a_bad_frame_alike(tmp_path: Path) -> None:
    frames = scene_frames(6)
    got: dict[int, tuple[list[Detections], dict[str, object], dict[str, object]]] = {}
    for processes in (0, 2):
        with linked(tmp_path, processes) as link:
            dets = answers(link, frames)
            err = bad_frame_error(link)
            got[processes] = dets, err, link.svc.status()["sources"]
    (threads, t_err, t_counts), (procs, p_err, p_counts) = got[0], got[2]
    assert [d.sequence for d in procs] == [d.sequence for d in threads] == list(range(6))
    for a, b in zip(threads, procs, strict=True):
        np.testing.assert_array_equal(a.boxes, b.boxes)
        assert a.class_names == b.class_names
        np.testing.assert_array_equal(a.track_ids, b.track_ids)
        assert a.states == b.states
    assert sum(len(d.boxes) for d in procs) >= 30 and "unknown" not in set(procs[0].class_names)
    assert p_err == t_err and (p_err["kind"], p_err["field"]) == ("wire", "depth")
    for key in ("frames_in", "frames_out", "dropped", "rejected"):
        assert p_counts["cam"][key] == t_counts["cam"][key]
    assert p_counts["(new sources)"]["rejected"] == t_counts["(new sources)"]["rejected"] == 1


def test_a_killed_worker_process_is_counted_and_replaced(tmp_path: Path) -> None:
    with linked(tmp_path, 1) as link:
        pool = link.svc._pool
        assert pool is not None
        frames = scene_frames(3)
        answers(link, frames[:1])
        (pid,) = pool.pids
        assert pid is not None
        os.kill(pid, signal.SIGKILL)
        publish_frame(link.client, frames[1], prefix=link.prefix)
        (err,) = errors_of(link.inbox, "cam")
        assert (err["kind"], err["sequence"]) == ("internal", None)
        assert "worker process preparing this frame died (exit code -9)" in str(err["message"])
        publish_frame(link.client, frames[2], prefix=link.prefix)  # after the replacement is up
        with link.inbox.cond:
            assert link.inbox.cond.wait_for(lambda: len(link.inbox.dets) == 2, 60)
        assert link.inbox.dets[-1].sequence == 2 and pool.restarts == 1
        counts = link.svc.status()["sources"]["cam"]
        assert (counts["frames_in"], counts["frames_out"], counts["rejected"]) == (3, 2, 1)
