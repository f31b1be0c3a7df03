"""Classification metrics from labels (numpy only): accuracy, per-class P/R/F1, confusion."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

__all__ = ["classification_metrics", "confusion_matrix"]


def confusion_matrix(y_true: NDArray[np.int64], y_pred: NDArray[np.int64],
                     num_classes: int) -> NDArray[np.int64]:
    """(C, C) counts, rows true class, columns predicted class."""
    m = np.zeros((num_classes, num_classes), np.int64)
    np.add.at(m, (np.asarray(y_true), np.asarray(y_pred)), 1)
    return m


def classification_metrics(y_true: NDArray[np.int64], y_pred: NDArray[np.int64],
                           classes: Sequence[str]) -> dict[str, Any]:
    """``{"accuracy", "macro_f1", "n", "per_class": {c: {precision, recall, f1, support}},
    "confusion": [[...]]}``; an empty class scores 0 (and support 0)."""
    c = len(classes)
    m = confusion_matrix(y_true, y_pred, c)
    tp = np.diag(m).astype(np.float64)
    predicted = m.sum(axis=0).astype(np.float64)
    support = m.sum(axis=1)
    precision = np.divide(tp, predicted, out=np.zeros(c), where=predicted > 0)
    recall = np.divide(tp, support, out=np.zeros(c), where=support > 0)
    denom = precision + recall
    f1 = np.divide(2 * precision * recall, denom, out=np.zeros(c), where=denom > 0)
    n = int(support.sum())
    per_class = {name: {"precision": float(precision[k]), "recall": float(recall[k]),
                        "f1": float(f1[k]), "support": int(support[k])}
                 for k, name in enumerate(classes)}
    present = support > 0
    return {"accuracy": float(tp.sum() / n) if n else 0.0,
            "macro_f1": float(f1[present].mean()) if present.any() else 0.0,
            "n": n, "per_class": per_class, "confusion": m.tolist()}
