"""The torch-free inference path: preprocessing, metadata, the onnxruntime Classifier."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from models.classifier import DEFAULT_MODEL, TABLETOP_MODEL, Classifier, ClassifierSettings, model_path
from models.metadata import FORMAT_KEY, UNKNOWN, ModelError, ModelMetadata, OpenSet
from models.preprocess import as_bgr, crop_batch, normalise, preprocess, resize_square, square_batch
from segmentation.core.errors import RgbdDetectError, ValidationError
from segmentation.frame import ChannelOrder
from segmentation.regions import Regions, crop_square
from segmentation.segment import Segmenter
from tests.segmentation.real_scenes import load_scene

ROOT = Path(__file__).resolve().parents[2]


def test_classifier_import_does_not_import_torch() -> None:
    code = ("import sys, models, models.classifier, models.preprocess, models.metadata\n"
            "c = models.classifier.Classifier.default()\n"
            "sys.exit(1 if 'torch' in sys.modules else 0)")
    done = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True,
                          timeout=60, check=False)
    assert done.returncode == 0, done.stderr or "torch was imported"


def test_preprocess_resizes_orders_and_normalises() -> None:
    crop = np.zeros((30, 50, 3), np.uint8)
    crop[..., 0] = 255  # pure blue in BGR
    gray = np.full((8, 8), 128, np.uint8)
    x = preprocess([crop, gray], size=16, channel_order=ChannelOrder.RGB,
                   mean=(0.5, 0.5, 0.5), std=(0.25, 0.25, 0.25))
    assert x.shape == (2, 3, 16, 16) and x.dtype == np.float32
    np.testing.assert_allclose(x[0, 2], 2.0, atol=1e-6)  # blue is the last RGB channel
    np.testing.assert_allclose(x[0, 0], -2.0, atol=1e-6)
    np.testing.assert_allclose(x[1], (128 / 255 - 0.5) / 0.25, atol=1e-5)
    bgr = preprocess(np.stack([crop, crop]), size=16, channel_order=ChannelOrder.BGR)
    np.testing.assert_allclose(bgr[:, 0], 1.0)


def test_preprocess_accepts_bgra_and_uint16() -> None:
    bgra = np.full((4, 4, 4), 200, np.uint8)
    assert as_bgr(bgra).shape == (4, 4, 3)
    assert as_bgr(np.full((4, 4), 65535, np.uint16)).max() == 255


@pytest.mark.parametrize(("bad", "match"), [
    (np.zeros((4, 4, 3), np.float32), "uint8"),
    (np.zeros((4, 4, 2), np.uint8), r"\(H, W\)"),
    ("not an image", "uint8 image"),
])
def test_preprocess_rejects_bad_crops(bad: object, match: str) -> None:
    with pytest.raises(ValidationError, match=match):
        preprocess([bad], size=8)  # type: ignore[list-item]


def test_metadata_round_trip_and_foreign_marker() -> None:
    meta = ModelMetadata(arch="fast", class_names=("a", "b"), input_size=64,
                         channel_order=ChannelOrder.RGB, mean=(0.5,) * 3, std=(0.25,) * 3,
                         metrics={"accuracy": 1.0})
    props = meta.to_props()
    assert ModelMetadata.from_props(props) == meta
    with pytest.raises(ModelError, match="not an rgbd-detect classifier"):
        ModelMetadata.from_props({k: v for k, v in props.items() if k != FORMAT_KEY})
    with pytest.raises(ModelError, match="format"):
        ModelMetadata.from_props({**props, FORMAT_KEY: "something-else/9"})
    with pytest.raises(ModelError, match="reserved"):
        ModelMetadata(arch="fast", class_names=("a", UNKNOWN), input_size=64,
                      channel_order=ChannelOrder.RGB, mean=(0.0,) * 3, std=(1.0,) * 3)


def test_open_set_metadata_round_trip_and_checks() -> None:
    meta = ModelMetadata(arch="fast", class_names=("a", "b"), input_size=64,
                         channel_order=ChannelOrder.RGB, mean=(0.5,) * 3, std=(0.25,) * 3,
                         open_set=OpenSet(temperature=1.5, threshold=0.7, false_accept_rate=0.01))
    assert meta.num_outputs == 3 and meta.num_classes == 2
    props = meta.to_props()
    assert ModelMetadata.from_props(props) == meta
    closed = ModelMetadata.from_props({k: v for k, v in props.items() if not k.endswith("open_set")})
    assert closed.open_set is None and closed.num_outputs == 2
    with pytest.raises(ModelError, match=r"open_set.threshold: got 1.5; accepted: 0 to 1"):
        OpenSet(temperature=1.0, threshold=1.5, false_accept_rate=0.01)
    bad = {**props, "rgbd_detect.open_set": '{"temperature": 1.0}'}
    with pytest.raises(ModelError, match="metadata open_set"):
        ModelMetadata.from_props(bad)


def test_a_closed_set_model_keeps_the_fixed_threshold() -> None:
    clf = Classifier(TABLETOP_MODEL)
    if clf.metadata.open_set is None:
        assert clf.min_confidence == 0.4
    assert Classifier(TABLETOP_MODEL, min_confidence=0.8).min_confidence == 0.8


def test_missing_and_garbage_files(tmp_path: Path) -> None:
    with pytest.raises(ModelError, match="not found"):
        Classifier(tmp_path / "nothing.onnx")
    junk = tmp_path / "junk.onnx"
    junk.write_bytes(b"\x00not onnx at all" * 10)
    with pytest.raises(ModelError, match="not a loadable ONNX model"):
        Classifier(junk)
    assert issubclass(ModelError, RgbdDetectError)


def test_foreign_onnx_file_is_rejected(tmp_path: Path) -> None:
    onnx = pytest.importorskip("onnx")
    from onnx import TensorProto, helper

    node = helper.make_node("Softmax", ["input"], ["probabilities"], axis=1)
    graph = helper.make_graph(
        [node], "foreign", [helper.make_tensor_value_info("input", TensorProto.FLOAT, [None, 4])],
        [helper.make_tensor_value_info("probabilities", TensorProto.FLOAT, [None, 4])])
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    path = tmp_path / "foreign.onnx"
    onnx.save(model, path)
    with pytest.raises(ModelError, match="not an rgbd-detect classifier"):
        Classifier(path)


def test_default_model_classifies_batches_and_thresholds() -> None:
    clf = Classifier.default(batch_size=3, intra_op_threads=1)
    assert clf.path == DEFAULT_MODEL and len(clf.classes) >= 2
    rng = np.random.default_rng(0)
    crops = [rng.integers(0, 256, (40 + i, 60, 3), dtype=np.uint8) for i in range(7)]
    res = clf.classify(crops)
    assert len(res) == 7 and res.probabilities.shape == (7, len(clf.classes))
    assert clf.metadata.open_set is not None  # the shipped model has an unknown output
    np.testing.assert_allclose(res.probabilities.sum(axis=1) + res.unknown_probabilities, 1.0,
                               atol=1e-5)
    assert (res.unknown_probabilities > 0).all()
    assert clf.min_confidence == clf.metadata.open_set.threshold
    rejected = res.confidences < clf.min_confidence
    np.testing.assert_array_equal(res.indices < 0, rejected)
    best = res.probabilities.argmax(axis=1)
    np.testing.assert_array_equal(res.indices[res.indices >= 0], best[res.indices >= 0])
    assert not res.probabilities.flags.writeable
    sure = Classifier.default(min_confidence=1.0).classify(crops)
    assert set(sure.labels.tolist()) == {UNKNOWN} and (sure.indices == -1).all()
    empty = clf.classify([])
    assert empty.probabilities.shape == (0, len(clf.classes))
    one_at_a_time = np.concatenate([clf.predict_proba([c]) for c in crops])
    assert one_at_a_time.shape == (7, len(clf.classes) + 1)
    np.testing.assert_allclose(one_at_a_time[:, :-1], res.probabilities, atol=1e-5)
    np.testing.assert_allclose(one_at_a_time[:, -1], res.unknown_probabilities, atol=1e-5)


def test_shipped_models_by_name(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    assert model_path(None) == model_path("") == DEFAULT_MODEL
    table = Classifier.from_settings(ClassifierSettings(model="tabletop"))
    assert table.path == TABLETOP_MODEL and {"box", "can"} <= set(table.classes)
    assert Classifier("default").path == DEFAULT_MODEL and "box" not in Classifier("default").classes
    with pytest.raises(ModelError, match=r"tabletp: not found; accepted: an ONNX file or a "
                                         r"shipped model's name \(default, tabletop\)"):
        Classifier("tabletp")
    monkeypatch.chdir(tmp_path)  # a file called like a shipped model is reached as ./NAME
    (tmp_path / "tabletop").write_bytes(TABLETOP_MODEL.read_bytes())
    assert model_path("./tabletop") == Path("tabletop") and model_path(Path("tabletop")) == Path("tabletop")


def test_classify_regions_cuts_the_squares() -> None:
    img = np.full((60, 80, 3), 255, np.uint8)
    labels = np.zeros((60, 80), np.int32)
    labels[10:30, 10:30] = 1
    labels[20:50, 40:70] = 2
    regions = Regions.from_labels(labels, valid=None, margin=3, preset="test")
    clf = Classifier.default()
    res = clf.classify_regions(img, regions)
    assert len(res) == 2
    np.testing.assert_allclose(res.probabilities,
                               clf.predict_proba(regions.crops(img))[:, :len(clf.classes)])


def test_settings_are_checked() -> None:
    with pytest.raises(ModelError, match="min_confidence"):
        ClassifierSettings(min_confidence=1.5)
    with pytest.raises(ModelError, match="batch_size"):
        Classifier.from_settings(ClassifierSettings(batch_size=0))


def _per_crop_reference(crop: np.ndarray, clf: Classifier) -> np.ndarray:
    """One crop's network input by the formula, on its own: resize, RGB, (x / 255 - mean) / std."""
    m = clf.metadata
    x = resize_square(as_bgr(crop), m.input_size)[..., ::-1].astype(np.float64) / 255.0
    return ((x - np.asarray(m.mean)) / np.asarray(m.std)).transpose(2, 0, 1)


@pytest.mark.parametrize("scene", ["desk_1", "uois_1", "realsense"])
def test_batch_preprocessing_matches_the_per_crop_path_on_real_crops(scene: str) -> None:
    frame = load_scene(scene)
    regions = Segmenter()(frame)  # the service's default segmentation
    clf = Classifier.default(batch_size=4)
    img = frame.bgr()
    whole = regions.crops(img)
    assert len(whole) >= 5 and any(c.shape[0] > clf.metadata.input_size for c in whole)
    want = np.stack([_per_crop_reference(c, clf) for c in whole])
    at_size = clf.crops(img, regions)  # cut at the input side: the same pixels
    assert at_size.shape == (len(whole), clf.metadata.input_size, clf.metadata.input_size, 3)
    np.testing.assert_array_equal(at_size, np.stack([resize_square(c, clf.metadata.input_size)
                                                     for c in whole]))
    for got in (clf.preprocess(whole), clf.preprocess(at_size)):
        assert got.dtype == np.float32 and got.flags.c_contiguous
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-5)
    # the classifier's answers: batched, one crop at a time, from whole crops or cut at size
    batched = clf.classify_regions(img, regions)
    alone = np.concatenate([clf.predict_proba([c]) for c in whole])
    np.testing.assert_allclose(batched.probabilities, alone[:, :len(clf.classes)], atol=1e-5)
    np.testing.assert_allclose(batched.unknown_probabilities, alone[:, -1], atol=1e-5)
    np.testing.assert_array_equal(batched.labels, clf.classify(whole).labels)


def test_crops_past_the_border_are_padded_as_crop_square_pads_them() -> None:
    rng = np.random.default_rng(1)
    img = rng.integers(0, 256, (50, 70, 3), dtype=np.uint8)
    squares = np.array([[-10, -5, 40], [50, 30, 30], [5, 5, 20], [0, 0, 64], [10, 10, 100]])
    got = crop_batch(img, squares, size=32)
    for i, sq in enumerate(squares):
        np.testing.assert_array_equal(got[i], crop_square(img, sq, size=32))
    with pytest.raises(ValidationError, match="square.side"):
        crop_batch(img, np.array([[0, 0, 0]]), size=32)
    with pytest.raises(ValidationError, match="overlapping"):
        crop_batch(img, np.array([[100, 100, 10]]), size=32)
    with pytest.raises(ValidationError, match="image"):
        crop_batch(np.zeros((5, 5, 3), np.float32), squares, size=32)  # type: ignore[arg-type]


def test_batch_steps_reject_bad_input() -> None:
    with pytest.raises(ValidationError, match="size"):
        square_batch([np.zeros((4, 4, 3), np.uint8)], size=0)
    with pytest.raises(ValidationError, match=r"crops\[1\].*uint8"):
        square_batch([np.zeros((4, 4, 3), np.uint8), np.zeros((4, 4, 3), np.float32)], size=8)
    with pytest.raises(ValidationError, match="normalisation"):
        preprocess([np.zeros((4, 4, 3), np.uint8)], size=8, std=(1.0, 0.0, 1.0))
    with pytest.raises(ValidationError, match="pixels"):
        normalise(np.zeros((2, 8, 8), np.uint8))
    with pytest.raises(ValidationError, match="out"):
        preprocess([np.zeros((4, 4, 3), np.uint8)], size=8, out=np.empty((2, 3, 8, 8), np.float32))
    out = np.empty((1, 3, 8, 8), np.float32)
    assert preprocess([np.zeros((4, 4, 3), np.uint8)], size=8, out=out) is out
