"""The crop classifier of the service: an rgbd-detect ONNX file run by onnxruntime.

No torch on this path (a test checks it): the service imports this module and nothing
else from ``models``.  Crops are preprocessed by :func:`models.preprocess.preprocess`, the
function training used, with the numbers read from the file's metadata: all crops of a
call (up to ``batch_size``) are resized into one batch, normalised at once and run in one
onnxruntime call.
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from models.metadata import INPUT_NAME, UNKNOWN, ModelError, ModelMetadata
from models.preprocess import crop_batch, preprocess
from segmentation.core.arrays import make_read_only
from segmentation.regions import Regions

__all__ = ["DEFAULT_MODEL", "SHIPPED_MODELS", "TABLETOP_MODEL", "Classification", "Classifier",
           "ClassifierSettings", "model_path"]

#: the model shipped with the package (trained on the fruits photos, see its MODEL_CARD.md)
DEFAULT_MODEL = Path(__file__).resolve().parent / "default" / "model.onnx"
#: the demo's model: the generated tabletop scenes' objects, as the segmentation crops them
TABLETOP_MODEL = Path(__file__).resolve().parent / "tabletop" / "model.onnx"
#: the shipped models by name: ``--model NAME`` and ``model = "NAME"`` in a config load them
SHIPPED_MODELS: dict[str, Path] = {"default": DEFAULT_MODEL, "tabletop": TABLETOP_MODEL}


#: the rejection threshold of a closed-set model (no calibrated one in its file)
_CLOSED_SET_THRESHOLD = 0.4


def model_path(spec: str | os.PathLike[str] | None) -> Path:
    """The ONNX file ``spec`` names: a shipped model's name (:data:`SHIPPED_MODELS`), a path,
    or None / "" for the shipped default.  A file literally called like a shipped model is
    reached as ``./NAME``."""
    if spec is None or str(spec) == "":
        return DEFAULT_MODEL
    if isinstance(spec, str) and spec in SHIPPED_MODELS:
        return SHIPPED_MODELS[spec]
    return Path(spec)


@dataclass(frozen=True, slots=True, kw_only=True)
class ClassifierSettings:
    """How the service runs the classifier."""

    model: str = ""
    """An ONNX file, or a shipped model's name ("default", "tabletop"); empty means "default"."""
    min_confidence: float | None = None
    """Minimum best-class probability, a fraction 0 to 1, to answer a class (else "unknown");
    higher gives fewer but surer labels.  Unset: the model's own calibrated threshold
    (open-set models, chosen for a stated false-accept rate on negatives, see its metadata),
    else 0.4."""
    batch_size: int = 32
    """Crops per onnxruntime call; larger amortises call overhead, costs memory."""
    intra_op_threads: int = 1
    """onnxruntime threads inside an operator; 0 lets it use every core (faster alone, but
    competes with segmentation)."""
    inter_op_threads: int = 1
    """onnxruntime threads across operators; these small nets gain nothing above 1."""

    def __post_init__(self) -> None:
        if self.min_confidence is not None and (
                not 0.0 <= self.min_confidence <= 1.0 or math.isnan(self.min_confidence)):
            raise ModelError(f"min_confidence: got {self.min_confidence!r}; accepted: 0 to 1")
        if self.batch_size < 1:
            raise ModelError(f"batch_size: got {self.batch_size!r}; accepted: an integer >= 1")
        for name in ("intra_op_threads", "inter_op_threads"):
            if getattr(self, name) < 0:
                raise ModelError(f"{name}: got {getattr(self, name)!r}; accepted: >= 0 (0 = auto)")


@dataclass(frozen=True, slots=True)
class Classification:
    """Results for n crops, n first.

    probabilities: (n, C) float32, columns in ``classes`` order; rows sum to 1 less
        ``unknown_probabilities``.
    indices: (n,) int64 best class, -1 where the model rejects the crop (its best class
        probability is below the threshold).
    confidences: (n,) float32 best-class probability.
    labels: (n,) str array, the class name or ``"unknown"``.
    unknown_probabilities: (n,) float32 probability of the ``unknown`` output (0 for a
        closed-set model).
    """

    probabilities: NDArray[np.float32]
    indices: NDArray[np.int64]
    confidences: NDArray[np.float32]
    labels: NDArray[np.str_]
    classes: tuple[str, ...]
    unknown_probabilities: NDArray[np.float32]

    def __len__(self) -> int:
        return int(self.probabilities.shape[0])


class Classifier:
    """Classify BGR uint8 crops with an rgbd-detect ONNX model.

    >>> clf = Classifier.default()                       # doctest: +SKIP
    >>> result = clf.classify([crop1, crop2])            # doctest: +SKIP
    >>> result.labels, result.probabilities.shape        # doctest: +SKIP
    """

    def __init__(
        self, path: str | os.PathLike[str] | None = None, *, min_confidence: float | None = None,
        batch_size: int = 32, intra_op_threads: int = 1, inter_op_threads: int = 1,
    ) -> None:
        self.settings = ClassifierSettings(
            model=str(path or ""), min_confidence=min_confidence, batch_size=batch_size,
            intra_op_threads=intra_op_threads, inter_op_threads=inter_op_threads)
        self.path = model_path(path)
        self._session, self.metadata = _open(self.path, self.settings)

    @classmethod
    def from_settings(cls, settings: ClassifierSettings) -> Classifier:
        return cls(settings.model or None, min_confidence=settings.min_confidence,
                   batch_size=settings.batch_size, intra_op_threads=settings.intra_op_threads,
                   inter_op_threads=settings.inter_op_threads)

    @classmethod
    def default(cls, **options: Any) -> Classifier:
        """The shipped model (``models/default/model.onnx``)."""
        return cls(DEFAULT_MODEL, **options)

    @property
    def classes(self) -> tuple[str, ...]:
        return self.metadata.class_names

    @property
    def min_confidence(self) -> float:
        """The rejection threshold in use: the setting, else the model's calibrated one."""
        if self.settings.min_confidence is not None:
            return self.settings.min_confidence
        if self.metadata.open_set is not None:
            return self.metadata.open_set.threshold
        return _CLOSED_SET_THRESHOLD

    def preprocess(self, crops: Sequence[NDArray[Any]] | NDArray[np.uint8], *,
                   out: NDArray[np.float32] | None = None) -> NDArray[np.float32]:
        """The network input for ``crops``, exactly as training built it (into ``out`` when
        given: an (n, 3, S, S) float32 array)."""
        m = self.metadata
        return preprocess(crops, size=m.input_size, channel_order=m.channel_order,
                          mean=m.mean, std=m.std, out=out)

    def crops(self, image: NDArray[np.uint8], regions: Regions) -> NDArray[np.uint8]:
        """The crop square of every region of ``image`` (BGR) cut at the network's input side,
        as one (n, S, S, 3) uint8 batch for :meth:`classify`: the same pixels as cutting the
        squares whole (``regions.crops(image)``) and letting :meth:`preprocess` resize them."""
        return crop_batch(image, regions.squares, size=self.metadata.input_size)

    def run(self, batch: NDArray[np.float32]) -> NDArray[np.float32]:
        """The network's outputs (n, C, or C + 1 with ``unknown`` last for an open-set model)
        for a preprocessed (n, 3, S, S) batch, ``batch_size`` crops per onnxruntime call."""
        n = int(batch.shape[0])
        out = np.empty((n, self.metadata.num_outputs), dtype=np.float32)
        step = self.settings.batch_size
        for start in range(0, n, step):
            (probs,) = self._session.run(None, {INPUT_NAME: batch[start:start + step]})[:1]
            out[start:start + step] = probs
        return out

    def predict_proba(self, crops: Sequence[NDArray[Any]] | NDArray[np.uint8]) -> NDArray[np.float32]:
        """The network's probabilities (n, outputs) of BGR uint8 crops of any size: the classes,
        then ``unknown`` for an open-set model.  ``batch_size`` crops at a time are resized
        into one batch, normalised at once and run in one onnxruntime call."""
        n = len(crops)
        out = np.empty((n, self.metadata.num_outputs), dtype=np.float32)
        if n == 0:
            return out
        step = self.settings.batch_size
        side = self.metadata.input_size
        buffer = np.empty((min(n, step), 3, side, side), dtype=np.float32)
        for start in range(0, n, step):
            chunk = crops[start:start + step]
            batch = self.preprocess(chunk, out=buffer[:len(chunk)])
            (probs,) = self._session.run(None, {INPUT_NAME: batch})[:1]
            out[start:start + len(chunk)] = probs
        return out

    def classify(self, crops: Sequence[NDArray[Any]] | NDArray[np.uint8]) -> Classification:
        """Probabilities and labels; a label is "unknown" below ``min_confidence``."""
        return self.decide(self.predict_proba(crops))

    __call__ = classify

    def classify_regions(self, image: NDArray[np.uint8], regions: Regions) -> Classification:
        """Classify the crop square of every region of ``image`` (BGR), in region order."""
        return self.classify(self.crops(image, regions))

    def decide(self, probabilities: NDArray[np.float32]) -> Classification:
        """Labels from the network's probabilities (see :meth:`predict_proba`): the best class,
        or "unknown" where its probability is below :attr:`min_confidence`."""
        out = np.asarray(probabilities, dtype=np.float32)
        c = self.metadata.num_classes
        probs = np.ascontiguousarray(out[:, :c])
        unknown = (np.ascontiguousarray(out[:, c]) if out.shape[1] > c
                   else np.zeros(out.shape[0], np.float32))
        n = probs.shape[0]
        best = probs.argmax(axis=1).astype(np.int64) if n else np.zeros(0, np.int64)
        conf = probs[np.arange(n), best] if n else np.zeros(0, np.float32)
        indices = np.where(conf >= self.min_confidence, best, -1).astype(np.int64)
        names = np.asarray((*self.classes, UNKNOWN))
        labels = names[indices]  # -1 picks UNKNOWN, the last entry
        return Classification(make_read_only(probs), make_read_only(indices),
                              make_read_only(conf.astype(np.float32)), make_read_only(labels),
                              self.classes, make_read_only(unknown))


def _open(path: Path, settings: ClassifierSettings) -> tuple[Any, ModelMetadata]:
    import onnxruntime as ort

    if not path.is_file():
        raise ModelError(f"model file {path}: not found; accepted: an ONNX file or a shipped "
                         f"model's name ({', '.join(SHIPPED_MODELS)})")
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = settings.intra_op_threads
    opts.inter_op_num_threads = settings.inter_op_threads
    opts.log_severity_level = 3
    try:
        session = ort.InferenceSession(str(path), sess_options=opts,
                                       providers=["CPUExecutionProvider"])
    except Exception as err:  # onnxruntime raises its own non-exported exception types
        raise ModelError(f"model file {path}: not a loadable ONNX model ({err})") from err
    props = dict(session.get_modelmeta().custom_metadata_map)
    meta = ModelMetadata.from_props(props, source=f"model file {path}")
    inputs = session.get_inputs()
    outputs = session.get_outputs()
    if len(inputs) != 1 or inputs[0].name != INPUT_NAME or len(outputs) < 1:
        raise ModelError(f"model file {path}: expected one input {INPUT_NAME!r}")
    shape = list(inputs[0].shape)
    if len(shape) != 4 or shape[1:] != [3, meta.input_size, meta.input_size]:
        raise ModelError(f"model file {path}: input shape {shape} does not match the metadata "
                         f"input size {meta.input_size}")
    out_shape = list(outputs[0].shape)
    if len(out_shape) != 2 or out_shape[1] != meta.num_outputs:
        raise ModelError(f"model file {path}: output shape {out_shape} does not match "
                         f"{meta.num_outputs} outputs ({meta.num_classes} classes"
                         f"{' and unknown' if meta.open_set else ''})")
    return session, meta
