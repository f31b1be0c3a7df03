"""The worker processes of service.worker_processes: the same prepared frames as in-process,
errors as the decoder raises them, the source's prior carried between frames, a killed
process replaced."""

from __future__ import annotations

import os
import signal
import time
from collections.abc import Iterator

import numpy as np
import pytest

from segmentation.frame import Frame
from segmentation.synthetic import SceneConfig, generate_scene
from service.net.wire import WireLimits, decode_message, encode_frame
from service.net.wireheader import WireError
from service.pipeline import Pipeline, PipelineSettings
from service.prepare_pool import PreparePool, WorkerError

SETTINGS = PipelineSettings(classify=False)


def frames(n: int, source: str = "cam") -> list[Frame]:
    base = generate_scene(SceneConfig(n_objects=(4, 4)), seed=11)[0]
    return [Frame(base.color, base.depth, base.intrinsics, base.channel_order, k, k, source)
            for k in range(n)]


@pytest.fixture(scope="module")
def pool() -> Iterator[PreparePool]:
    p = PreparePool(2, settings=SETTINGS, limits=WireLimits())
    try:
        yield p
    finally:
        p.close()


def test_frames_are_prepared_as_in_process_and_the_prior_travels(pool: PreparePool) -> None:
    here = Pipeline(SETTINGS)
    for f in frames(3):
        done = pool.prepare(encode_frame(f), source="cam", radial=False)
        local = here.prepare(decode_message(encode_frame(f), source="cam")[0])
        np.testing.assert_array_equal(done.prepared.regions.boxes, local.regions.boxes)
        np.testing.assert_array_equal(done.prepared.crops, local.crops)
        assert done.prepared.frame.sequence == f.sequence
        assert done.prepared.regions.labels.shape == (0, 0)  # kept in the worker
        assert done.prior == here.segmenter.prior("cam")  # the plane here is the one it reused
        pool.keep("cam", done)
    assert done.prior is not None and done.prior.plane is not None and done.prior.plane.reused


def test_an_undecodable_frame_comes_back_as_the_decoders_error(pool: PreparePool) -> None:
    bad = encode_frame(frames(1)[0])[:-10]
    with pytest.raises(WireError) as local:
        decode_message(bad, source="cam")
    with pytest.raises(WorkerError) as remote:
        pool.prepare(bad, source="cam", radial=False)
    err = remote.value
    assert (err.stage, err.kind, err.field, err.sequence, str(err), err.trace) == (
        "decode", "wire", local.value.field, local.value.sequence, str(local.value), "")


def test_a_killed_process_is_answered_as_internal_and_replaced() -> None:
    pool = PreparePool(1, settings=SETTINGS, limits=WireLimits())
    try:
        (pid,) = pool.pids
        assert pid is not None
        f = encode_frame(frames(1)[0])
        os.kill(pid, signal.SIGKILL)
        time.sleep(0.2)
        with pytest.raises(WorkerError) as err:
            pool.prepare(f, source="cam", radial=False)
        assert (err.value.stage, err.value.kind) == ("crash", "internal")
        assert "died (exit code -9)" in str(err.value)
        done = pool.prepare(f, source="cam", radial=False)  # waits for the replacement
        assert len(done.prepared.regions) == 4
        assert pool.restarts == 1 and pool.pids[0] not in (None, pid)
    finally:
        pool.close()
