"""The open-set end of a training run: calibrate the best network on the validation side,
choose its rejection threshold, and score the exported file on the held-out negatives.

The temperature and threshold go into the checkpoint (``open_set``), from which the
export folds the temperature into the network and writes both into the ONNX metadata.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

import numpy as np
import torch

from models.classifier import Classifier
from models.nets import ClassifierNet
from segmentation.core.settings import atomic_write_bytes
from training.config import TrainConfig
from training.openset import (
    best_known,
    choose_threshold,
    fit_temperature,
    open_set_metrics,
    softmax,
    source_weights,
)
from training.reports import contact_sheet_png, open_set_png
from training.trainset import TrainData

__all__ = ["calibrate", "score_open_set"]

_WORST = 24  # false accepts shown in false_accepts.png
_MIN_ACCEPTED = 0.5  # below this share of validation class crops accepted, the run warns

logger = logging.getLogger(__name__)


@torch.no_grad()
def _logits(model: ClassifierNet, x: np.ndarray) -> np.ndarray:
    model.eval()
    outs = [model.logits(torch.from_numpy(x[i:i + 128])).numpy() for i in range(0, len(x), 128)]
    return np.concatenate(outs) if outs else np.zeros((0, model.num_classes), np.float32)


def calibrate(model: ClassifierNet, data: TrainData, cfg: TrainConfig) -> dict[str, Any]:
    """The ``open_set`` table of the checkpoint: temperature, threshold, the target and the
    validation figures at that threshold (with a ``warning`` when it rejects most of the
    classes' own crops)."""
    c = len(data.classes)
    logits = _logits(model, data.val_x)
    t = fit_temperature(logits, data.val_y)
    probs = softmax(logits, t)
    best, conf = best_known(probs, c)
    neg = data.val_y == c
    nc = cfg.negatives
    threshold = choose_threshold(conf[neg], false_accept_rate=nc.false_accept_rate,
                                 floor=nc.min_threshold,
                                 weights=source_weights(data.val_negative_sources))
    val = open_set_metrics(conf[~neg], best[~neg] == data.val_y[~neg], conf[neg], threshold)
    if val["known_accepted_rate"] < _MIN_ACCEPTED:
        val["warning"] = (
            f"the model rejects {1 - val['known_accepted_rate']:.0%} of the validation crops of "
            f"its classes as unknown (temperature {t:.3g}, threshold {threshold:.3f}): too few "
            "crops of the classes for the negatives, or too few epochs; capture or build more "
            "crops, or train longer")
        logger.warning("open set: %s", val["warning"])
    return {"temperature": t, "threshold": threshold, "false_accept_rate": nc.false_accept_rate,
            "val": val}


def score_open_set(model_path: Path, data: TrainData, run: Path, *, threads: int) -> dict[str, Any]:
    """Open-set figures of the exported model (onnxruntime) on the held-out side: known crops
    (test, else validation) and the test negatives; writes ``open_set.png`` (confidence of
    known crops and negatives against the threshold) and ``false_accepts.png``."""
    clf = Classifier(model_path, intra_op_threads=threads)
    c = len(data.classes)
    known_x, known_y = ((data.test_x, data.test_y) if len(data.test_y)
                        else (data.val_x[data.val_y < c], data.val_y[data.val_y < c]))
    negatives = list(data.test_negatives or data.val_negatives)
    kb, kc = best_known(clf.run(known_x), c)
    neg_res = clf.classify(negatives)
    metrics = open_set_metrics(kc, kb == known_y, neg_res.confidences, clf.min_confidence)
    metrics["negatives_side"] = "test" if data.test_negatives else "val"
    metrics["negatives_per_side"] = dict(data.negative_counts or {})
    atomic_write_bytes(run / "open_set.png", open_set_png(
        kc, neg_res.confidences, clf.min_confidence,
        title=f"known accuracy {metrics['known_accuracy']:.3f}, false accepts "
              f"{metrics['false_accept_rate']:.1%} of {len(negatives)} negatives"))
    wrong = np.flatnonzero(neg_res.indices >= 0)
    wrong = wrong[np.argsort(-neg_res.confidences[wrong], kind="stable")][:_WORST]
    items = [(negatives[i], f"{neg_res.labels[i]} {neg_res.confidences[i]:.2f}") for i in wrong]
    atomic_write_bytes(run / "false_accepts.png", contact_sheet_png(
        [(f"negatives given a class (class p), {len(wrong)} shown" if len(wrong)
          else "no negative given a class", items)], cols=8))
    return metrics
