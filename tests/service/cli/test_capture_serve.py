"""Issue 15, capture: record one object at a time moving on the robot's table, ``dataset
capture`` each recording, ``train`` on the three captures, ``serve`` the model and ask the
service, over Zenoh, about a new scene holding the three objects and a fourth one that was
never captured.

The scenes are generated.  The table is the same in every recording and in the new scene (the
robot's own table, as docs/training.md tells users to record it); the camera pose, the light,
the layout and the sensor noise differ in every scene.  The objects keep their size and look
from scene to scene (their generator specs are reused), so "the same object" is the same
object.  Fruits are tinted (``FruitTexture.TINTED``): the photo texture draws every fruit as a
white outline drawing, which no camera would see.

Negatives are the shipped photos, the textures and two frames of the empty table (the
negatives the docs say matter most); ``scenes = 0`` leaves out the generated clutter, so no
box, can or fruit other than the three captured ones is in the training data.
"""

from __future__ import annotations

import dataclasses
import json
import math
import threading
import uuid
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest

from segmentation.folder_recording import write_recording
from segmentation.frame import Frame
from segmentation.synthetic import FruitTexture, GroundTruth, SceneConfig, load_photos
from segmentation.synthetic.layout import ObjectSpec, SceneSpec, _place, sample_scene
from segmentation.synthetic.sequence import SCENE_STREAM, _frames, _rng
from service.cli import main
from service.detections import Detections
from service.net.client import open_session, publish_frame, subscribe_detections
from service.net.config import ZenohSettings
from tests.conftest import box_iou
from tests.service.conftest import start_service, wait_alive

pytestmark = [pytest.mark.train, pytest.mark.slow]

CAPTURE = SceneConfig(width=320, height=240, n_frames=60, n_objects=(0, 0), moving_fraction=1.0,
                      slow_fraction=0.0, table_edge_probability=0.0, back_wall_probability=0.0,
                      distance_range=(0.6, 0.9), fruit_texture=FruitTexture.TINTED)
"""One object moving fast on an endless table 0.6-0.9 m away, 60 frames (4 s at 15 fps)."""
NEW_SCENE = dataclasses.replace(CAPTURE, n_frames=1, moving_fraction=0.0, touching_fraction=0.0,
                                min_gap_m=0.05, distance_range=(0.6, 1.0))
"""The new scene: one frame, the four objects apart (recognition, not segmentation, is tested)."""
TABLE_SEED = 500
"""The robot's table (its surface and floor) in every scene."""
CAPTURED = {"lemon": 1, "soup_can": 3, "cereal_box": 10}
"""Label -> seed whose one-object scene draws the object: a lemon, a dark red can, a pink
striped box."""
NEVER_CAPTURED = 11
"""Seed of the fourth object: a green striped box, in no recording and no negative.  Its colour
is unlike the three captured objects'.  Without generated clutter (``scenes = 0``) the model
tells objects mostly by colour: on the 20 new scenes of seeds 100-119 this box came out
``unknown`` 20 times, a blue box 3, an orange (named lemon), an apple, a green and a teal can
(named soup_can or cereal_box) 0; with the default negatives 20, 20, 4, 4, 9 and 8."""
NEW_SCENE_SEED = 100
RECORDING_SEEDS = {"lemon": 502, "soup_can": 504, "cereal_box": 505}
"""Camera pose, light, start and motion of each recording: seeds whose object travels 0.4 m or
more (a user moves the object across the view; one stuck at an image edge gives few views)."""
EMPTY_TABLE_SEED = 506
TRAIN_TOML = """\
[train]
epochs = 12
patience = 12
time_budget_s = 150
augment_preset = "objects"

[train.negatives]
scenes = 0
squares_per_photo = 20
regions_per_photo = 15
textures = 200
dirs = ["{negatives}"]
"""
"""Fixed epochs (the time budget only guards the run), the ``objects`` recipe (they are
objects; skips the auto check), half the shipped photo and texture negatives (for time)."""
ANSWER_TIMEOUT_S = 60.0


def object_of(seed: int) -> ObjectSpec:
    """The object the one-object scene of ``seed`` draws (kind, size, look)."""
    cfg = dataclasses.replace(CAPTURE, n_objects=(1, 1))
    (obj,) = sample_scene(cfg, _rng(seed, SCENE_STREAM), load_photos(cfg.photo_split)).objects
    return obj


def on_the_table(objects: list[ObjectSpec], cfg: SceneConfig, seed: int, *,
                 moving: bool) -> SceneSpec:
    """A scene of ``cfg`` on the robot's table with ``objects`` placed anew (camera, light and
    layout from ``seed``); moving objects go at 0.1-0.3 m/s, curving."""
    photos = load_photos(cfg.photo_split)
    table = sample_scene(CAPTURE, _rng(TABLE_SEED, SCENE_STREAM), photos).workspace.table
    for attempt in range(20):
        rng = _rng(seed, SCENE_STREAM, attempt)
        base = sample_scene(cfg, rng, photos)
        base = dataclasses.replace(base, workspace=dataclasses.replace(base.workspace, table=table))
        placed = _place([dataclasses.replace(o, id=i + 1) for i, o in enumerate(objects)],
                        base.workspace, rng)
        if len(placed) == len(objects):
            break
    else:
        raise AssertionError(f"seed {seed}: no room for {len(objects)} objects")
    if moving:
        placed = [dataclasses.replace(o, moving=True, speed=float(rng.uniform(0.1, 0.3)),
                                      heading=float(rng.uniform(0.0, 2.0 * math.pi)),
                                      turn_rate=float(rng.uniform(-0.5, 0.5))) for o in placed]
    return dataclasses.replace(base, objects=tuple(placed))


def render(cfg: SceneConfig, scene: SceneSpec, seed: int) -> Iterator[tuple[Frame, GroundTruth]]:
    return _frames(cfg, seed, scene, load_photos(cfg.photo_split))


def truth_box(truth: GroundTruth, object_id: int) -> tuple[int, int, int, int]:
    (index,) = np.flatnonzero(truth.ids == object_id)
    ys, xs = np.nonzero(truth.labels == index + 1)
    return int(xs.min()), int(ys.min()), int(xs.max() - xs.min() + 1), int(ys.max() - ys.min() + 1)


def train_on_captures(root: Path) -> tuple[Path, dict[str, int]]:
    """Record and capture each object, write the empty-table negatives, train; the model
    file and the crops kept per label."""
    data, negatives = root / "data", root / "negatives"
    kept: dict[str, int] = {}
    for label, seed in CAPTURED.items():
        rec = root / f"rec_{label}"
        scene = on_the_table([object_of(seed)], CAPTURE, RECORDING_SEEDS[label], moving=True)
        write_recording(rec, (f for f, _ in render(CAPTURE, scene, RECORDING_SEEDS[label])),
                        fps=CAPTURE.fps)
        assert main(["dataset", "capture", str(rec), "--label", label, "--out", str(data),
                     "--quiet"]) == 0
        kept[label] = len(list((data / label).glob("*.png")))
    empty = dataclasses.replace(CAPTURE, n_frames=2)
    negatives.mkdir()
    for f, _ in render(empty, on_the_table([], empty, EMPTY_TABLE_SEED, moving=False),
                       EMPTY_TABLE_SEED):
        assert cv2.imwrite(str(negatives / f"empty_table_{f.sequence}.png"), f.bgr())
    cfg = root / "train.toml"
    cfg.write_text(TRAIN_TOML.format(negatives=negatives))
    run = root / "run"
    assert main(["train", str(data), "--out", str(run), "--config", str(cfg), "--threads", "1",
                 "--quiet"]) == 0
    return run / "model.onnx", kept


class Answers:
    """Detections received, by sequence number."""

    def __init__(self) -> None:
        self.by_sequence: dict[int, Detections] = {}
        self.cond = threading.Condition()

    def __call__(self, det: Detections, _extras: dict[str, Any]) -> None:
        with self.cond:
            self.by_sequence[det.sequence] = det
            self.cond.notify_all()

    def wait(self, sequence: int) -> Detections | None:
        with self.cond:
            self.cond.wait_for(lambda: sequence in self.by_sequence, timeout=ANSWER_TIMEOUT_S)
            return self.by_sequence.get(sequence)


def test_three_captured_objects_are_served_by_name_and_a_fourth_is_unknown(tmp_path: Path) -> None:
    pytest.importorskip("torch", reason="train needs the train extra")
    model, kept = train_on_captures(tmp_path)
    assert all(n >= 15 for n in kept.values()), kept  # a moving object gives a crop per new view
    metrics = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert metrics["accuracy"] >= 0.9 and metrics["open_set"]["known_accuracy"] >= 0.9, metrics

    objects = [object_of(seed) for seed in (*CAPTURED.values(), NEVER_CAPTURED)]
    expected = [*CAPTURED, "unknown"]
    scene = on_the_table(objects, NEW_SCENE, NEW_SCENE_SEED, moving=False)
    frame, truth = next(render(NEW_SCENE, scene, NEW_SCENE_SEED))
    assert sorted(truth.ids.tolist()) == [1, 2, 3, 4]  # all four in view
    frame = dataclasses.replace(frame, source="table", sequence=7)

    prefix = f"t{uuid.uuid4().hex[:8]}"
    proc, endpoint = start_service(prefix, instance="svc-capture", extra=["--model", str(model)])
    try:
        with open_session(ZenohSettings(mode="peer", connect=(endpoint,), multicast=False)) as s:
            wait_alive(s, prefix, "svc-capture", proc)
            answers = Answers()
            sub = subscribe_detections(s, answers, prefix=prefix, source="table")
            try:
                publish_frame(s, frame, prefix=prefix)
                det = answers.wait(7)
            finally:
                sub.undeclare()  # type: ignore[no-untyped-call]
    finally:
        if proc.poll() is None:
            proc.terminate()
        proc.wait(timeout=30)
    assert det is not None, "the service did not answer"

    answered: dict[str, tuple[str, int, float]] = {}
    for object_id, name in enumerate(expected, start=1):
        box = truth_box(truth, object_id)
        ious = [box_iou(box, b) for b in det.boxes]
        k = int(np.argmax(ious))
        assert ious[k] >= 0.5, f"{name}: no detection matches its box {box} (best IoU {ious[k]:.2f})"
        answered[name] = (det.class_names[k], int(det.class_ids[k]), float(det.scores[k]))
    for name in CAPTURED:
        assert answered[name][0] == name, answered
    assert answered["unknown"][:2] == ("unknown", -1), answered
