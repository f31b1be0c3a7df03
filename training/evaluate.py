"""``evaluate``: score an ONNX classifier on a data folder (onnxruntime, no torch).

Writes ``metrics.json`` (accuracy, per-class precision/recall/F1/support, confusion),
``confusion.json`` and ``confusion.png``, ``worst.png`` (the most confident mistakes) and
``predictions.csv``.  Everything is computed first and written at the end, each file
atomically, so bad input leaves nothing behind.
"""

from __future__ import annotations

import csv
import io
import json
import os
from pathlib import Path
from typing import Any, Literal

import numpy as np

from models.classifier import Classifier
from models.metadata import UNKNOWN
from segmentation.core.settings import atomic_write_bytes, atomic_write_text
from training.config import DatasetError
from training.data import DataIndex, load_images, negatives_dir, scan
from training.metrics import classification_metrics, confusion_matrix
from training.negatives import photo_files
from training.reports import confusion_png, contact_sheet_png
from training.splits import load_split

__all__ = ["evaluate", "write_json"]

Subset = Literal["train", "val", "test"]


def write_json(path: str | os.PathLike[str], data: Any) -> None:
    atomic_write_text(path, json.dumps(data, indent=1, sort_keys=True) + "\n")


def _select(data_dir: str | Path, classes: tuple[str, ...], split_file: str | Path | None,
            subset: Subset) -> DataIndex:
    index = scan(data_dir, min_classes=1)
    unknown = [c for c in index.classes if c not in classes]
    if unknown:
        raise DatasetError(f"data folder {data_dir}: class folder(s) {unknown} are not classes "
                           f"of the model ({', '.join(classes)})")
    if split_file is None:
        return index
    split = load_split(split_file)
    paths = getattr(split, subset)
    if not paths:
        raise DatasetError(f"split file {split_file}: the {subset} side is empty")
    return index.subset(paths)


def scan_negatives(folder: Path) -> DataIndex:
    """The images of a negatives folder as a one-class index."""
    files = photo_files([folder])
    return DataIndex(folder, (UNKNOWN,), tuple(f.relative_to(folder).as_posix() for f in files),
                     np.zeros(len(files), np.int64))


def evaluate(model: str | Path, data_dir: str | Path, out_dir: str | Path | None = None, *,
             split_file: str | Path | None = None, subset: Subset = "test", worst: int = 24,
             min_confidence: float | None = None, threads: int = 1) -> dict[str, Any]:
    """Metrics of ``model`` on ``data_dir`` (or on one side of a saved split of it).

    ``accuracy`` is the best class's; ``accuracy_with_rejection`` counts an ``unknown``
    answer (below ``min_confidence``, unset: the model's calibrated threshold) as a mistake.
    The data folder's ``unknown/`` crops (negatives) give the ``false_accept_rate``.
    With ``out_dir``, the report files are written there.  Returns the metrics dict.
    """
    clf = Classifier(model, min_confidence=min_confidence, intra_op_threads=threads)
    classes = clf.classes
    index = _select(data_dir, classes, split_file, subset)
    images = load_images(index)
    to_model = np.asarray([classes.index(c) for c in index.classes], np.int64)
    y_true = to_model[index.labels]
    result = clf.classify(images)
    y_pred = result.probabilities.argmax(axis=1).astype(np.int64)
    metrics = classification_metrics(y_true, y_pred, classes)
    open_confusion = confusion_matrix(y_true, np.where(result.indices < 0, len(classes), y_pred),
                                      len(classes) + 1)[:len(classes)]
    metrics.update(unknown_rate=float((result.indices < 0).mean()),
                   predict_percent=clf.min_confidence,  # the metrics.json key runs have written
                   accuracy_with_rejection=float((result.indices == y_true).mean()),
                   confusion_with_unknown=open_confusion.tolist(),
                   open_set_model=clf.metadata.open_set is not None,
                   model=str(model), data_dir=str(data_dir),
                   subset=subset if split_file is not None else "all")
    neg_dir = negatives_dir(data_dir)
    if neg_dir is not None and split_file is None:
        negs = clf.classify(load_images(scan_negatives(neg_dir)))
        metrics.update(negatives_n=len(negs),
                       false_accept_rate=float((negs.indices >= 0).mean()) if len(negs) else 0.0)
    if out_dir is None:
        return metrics
    wrong = np.flatnonzero(y_pred != y_true)
    wrong = wrong[np.argsort(-result.confidences[wrong], kind="stable")][:worst]
    items = [(images[i], f"{classes[y_true[i]]}>{classes[y_pred[i]]} {result.confidences[i]:.2f}")
             for i in wrong]
    title = (f"most confident mistakes (true>predicted p), {len(wrong)} of "
             f"{int((y_pred != y_true).sum())}" if len(wrong) else "no misclassified crops")
    worst_png = contact_sheet_png([(title, items)], cols=8)
    far = (f", false accepts {metrics['false_accept_rate']:.1%} of {metrics['negatives_n']} "
           "negatives" if "negatives_n" in metrics else "")
    conf_png = confusion_png(open_confusion, classes, title=(
        f"accuracy {metrics['accuracy']:.3f}, with 'unknown' at p<{clf.min_confidence:.2f} "
        f"{metrics['accuracy_with_rejection']:.3f} (n={metrics['n']}){far}"))
    buf = io.StringIO()
    writer = csv.writer(buf)
    writer.writerow(["path", "true", "predicted", "confidence", "label"])
    for i, rel in enumerate(index.paths):
        writer.writerow([rel, classes[y_true[i]], classes[y_pred[i]],
                         f"{result.confidences[i]:.4f}", str(result.labels[i])])
    out = Path(out_dir)
    write_json(out / "metrics.json", metrics)
    write_json(out / "confusion.json", {"classes": list(classes), "rows": "true",
                                        "columns": "predicted", "matrix": metrics["confusion"]})
    atomic_write_bytes(out / "confusion.png", conf_png)
    atomic_write_bytes(out / "worst.png", worst_png)
    atomic_write_text(out / "predictions.csv", buf.getvalue())
    return metrics
