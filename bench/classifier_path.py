"""The service's classifier path on the labelled real frames, before and after issue 17.

Each frame (``tests/segmentation/real_scenes.py``) is segmented once by
``service.pipeline.Pipeline``; then the path before issue 17 (full-size crops, each resized and
normalised on its own) is timed against the current one (crops cut at the input side into one
batch, normalised at once, one onnxruntime call), in ms per frame and per crop with their
ratio, and the network alone; then two threads run the whole pipeline back to back on those
frames (the service's two workers, saturated), with onnxruntime on 1 and on 2 intra-op threads:

    python -m bench.classifier --path [--rounds 30]

(run from the repository root).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import replace
from functools import partial

import numpy as np

from models.classifier import Classifier, ClassifierSettings
from models.preprocess import as_bgr, resize_square
from segmentation.frame import ChannelOrder, Frame
from segmentation.regions import Regions
from service.pipeline import Pipeline, PipelineSettings

__all__ = ["path_bench"]

PATH_SCENES = ("desk_1", "desk_2", "tum_office", "uois_1", "uois_2", "rtabmap_17", "nyu",
               "realsense")


def _per_crop_input(clf: Classifier, crops: list[np.ndarray]) -> np.ndarray:
    """The network input as the classifier built it before issue 17: every full-size crop
    resized on its own into a uint8 batch, then channel flip, float conversion, scale, offset
    and transpose, each as a new array."""
    m = clf.metadata
    batch = np.empty((len(crops), m.input_size, m.input_size, 3), dtype=np.uint8)
    for i, crop in enumerate(crops):
        batch[i] = resize_square(as_bgr(crop), m.input_size)
    if m.channel_order is ChannelOrder.RGB:
        batch = batch[..., ::-1]
    mean, std = np.asarray(m.mean, np.float32), np.asarray(m.std, np.float32)
    out = batch.astype(np.float32) * (1.0 / (255.0 * std)).astype(np.float32) - mean / std
    return np.ascontiguousarray(out.transpose(0, 3, 1, 2))


def _old_path(clf: Classifier, image: np.ndarray, regions: Regions) -> np.ndarray:
    """Crops, preprocessing and network as before issue 17 (the crops were cut in prepare)."""
    return clf.run(_per_crop_input(clf, regions.crops(image)))


def _new_path(clf: Classifier, image: np.ndarray, regions: Regions) -> np.ndarray:
    return clf.predict_proba(clf.crops(image, regions))


def _old_input(clf: Classifier, image: np.ndarray, regions: Regions) -> np.ndarray:
    return _per_crop_input(clf, regions.crops(image))


def _new_input(clf: Classifier, image: np.ndarray, regions: Regions) -> np.ndarray:
    return clf.preprocess(clf.crops(image, regions))


def _paired(fns: list[Callable[[], object]], *, rounds: int) -> np.ndarray:
    """Median seconds of each of ``fns``, called in turn ``rounds`` times (after 3 warm-up
    rounds), so a slow spell of the shared machine falls on all of them alike."""
    times = np.zeros((rounds + 3, len(fns)))
    for r in range(rounds + 3):
        for j, fn in enumerate(fns):
            t0 = time.perf_counter()
            fn()
            times[r, j] = time.perf_counter() - t0
    return np.asarray(np.median(times[3:], axis=0))


def _saturated(frames: list[Frame], *, intra: int, threads: int, seconds: float) -> tuple[float, float]:
    """Frames/s and median classify ms of ``threads`` threads each running the whole
    pipeline (its own tracker per thread) on ``frames`` in turn for ``seconds``."""
    pipe = Pipeline(PipelineSettings(classifier=ClassifierSettings(intra_op_threads=intra)))
    for f in frames:  # warm-up: every batch size once
        pipe(f)
    done: list[float] = []
    stop = time.perf_counter() + seconds

    def work(k: int) -> None:
        own = [replace(f, source=f"{f.source}-{k}") for f in frames]
        i = k
        while time.perf_counter() < stop:
            done.append(pipe(own[i % len(own)]).timings_ms["classify"])
            i += 1

    t0 = time.perf_counter()
    pool = [threading.Thread(target=work, args=(k,)) for k in range(threads)]
    for t in pool:
        t.start()
    for t in pool:
        t.join()
    return len(done) / (time.perf_counter() - t0), float(np.median(done))


def path_bench(rounds: int) -> None:
    """The service's classifier path on real frames, before and after issue 17 (see --path)."""
    from tests.segmentation.real_scenes import load_scene

    clf = Classifier(intra_op_threads=1)
    pipe = Pipeline(classifier=clf)
    frames = [load_scene(name) for name in PATH_SCENES]
    print(f"classifier path on real frames, model {clf.path.parent.name}, input "
          f"{clf.metadata.input_size}, onnxruntime 1 intra-op thread, median of {rounds} (ms)")
    print(f"{'frame':12s} {'crops':>5s} {'before':>7s} {'after':>7s} {'ratio':>6s} "
          f"{'before/crop':>11s} {'after/crop':>10s} {'prep before':>11s} {'prep after':>10s} "
          f"{'network/crop':>12s}")
    tot = np.zeros(5)
    n_all = 0
    for name, f in zip(PATH_SCENES, frames, strict=True):
        regions = pipe.prepare(f).regions
        img, n = f.bgr(), len(regions)
        if not np.array_equal(_old_path(clf, img, regions), _new_path(clf, img, regions)):
            raise SystemExit(f"bench: {name}: the two paths disagree")
        batch = clf.preprocess(clf.crops(img, regions))
        t = _paired([partial(_old_path, clf, img, regions), partial(_new_path, clf, img, regions),
                     partial(_old_input, clf, img, regions), partial(_new_input, clf, img, regions),
                     partial(clf.run, batch)], rounds=rounds) * 1e3
        tot += t
        n_all += n
        print(f"{name:12s} {n:5d} {t[0]:7.2f} {t[1]:7.2f} {t[0] / t[1]:5.2f}x {t[0] / n:11.3f} "
              f"{t[1] / n:10.3f} {t[2]:11.2f} {t[3]:10.2f} {t[4] / n:12.3f}")
    print(f"{'all':12s} {n_all:5d} {tot[0]:7.2f} {tot[1]:7.2f} {tot[0] / tot[1]:5.2f}x "
          f"{tot[0] / n_all:11.3f} {tot[1] / n_all:10.3f} {tot[2]:11.2f} {tot[3]:10.2f} "
          f"{tot[4] / n_all:12.3f}")
    print("(before: crops cut whole, each resized and normalised on its own; after: cut at the "
          "input side into one batch, normalised at once; both one onnxruntime call a frame; "
          "the outputs are checked identical)")
    print("\nthe whole pipeline on these frames in turn, saturated, 8 s each "
          "(frames/s; classify ms per frame, median)")
    print(f"{'threads':>7s} {'intra 1 fps':>11s} {'classify':>8s} {'intra 2 fps':>11s} "
          f"{'classify':>8s} {'ratio 2/1':>9s}")
    for threads in (1, 2):
        one = _saturated(frames, intra=1, threads=threads, seconds=8.0)
        two = _saturated(frames, intra=2, threads=threads, seconds=8.0)
        print(f"{threads:7d} {one[0]:11.1f} {one[1]:8.2f} {two[0]:11.1f} {two[1]:8.2f} "
              f"{two[0] / one[0]:8.2f}x")
