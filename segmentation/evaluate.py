"""Scoring segmentation and measurement against ground-truth masks and 3D points.

Regions and truth objects are matched one-to-one by mask IoU with an optimal assignment
(scipy's ``linear_sum_assignment``); a match counts at IoU >= ``iou_threshold``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import linear_sum_assignment

from segmentation.core.errors import ValidationError, describe

__all__ = ["FrameScore", "SegmentationScore", "mask_iou_matrix", "score_frame"]


def mask_iou_matrix(pred: NDArray[np.int32], truth: NDArray[np.int32], n_pred: int,
                    n_truth: int) -> NDArray[np.float64]:
    """IoU of every predicted region (label i + 1) with every truth object (label j + 1)."""
    if pred.shape != truth.shape:
        raise ValidationError("pred", describe(pred), f"a label image of shape {truth.shape}")
    p = pred.ravel().astype(np.int64)
    t = truth.ravel().astype(np.int64)
    joint = np.bincount(p * (n_truth + 1) + t, minlength=(n_pred + 1) * (n_truth + 1))
    joint = joint.reshape(n_pred + 1, n_truth + 1)
    area_p = joint.sum(axis=1)[1:]
    area_t = joint.sum(axis=0)[1:]
    inter = joint[1:, 1:].astype(np.float64)
    union = area_p[:, None] + area_t[None, :] - inter
    return np.asarray(np.divide(inter, union, out=np.zeros_like(inter), where=union > 0), np.float64)


@dataclass(frozen=True, slots=True)
class FrameScore:
    """Matches of one frame: pairs (region, truth) with their IoU and distance error."""

    n_pred: int
    n_truth: int
    matched_pred: NDArray[np.int64]
    matched_truth: NDArray[np.int64]
    iou: NDArray[np.float64]
    distance_error_m: NDArray[np.float64]


def score_frame(pred_labels: NDArray[np.int32], n_pred: int, truth_labels: NDArray[np.int32],
                n_truth: int, *, pred_distance: NDArray[np.float64] | None = None,
                truth_distance: NDArray[np.float64] | None = None,
                iou_threshold: float = 0.5) -> FrameScore:
    """Optimal one-to-one matching by IoU; pairs below ``iou_threshold`` are not matches."""
    iou = mask_iou_matrix(pred_labels, truth_labels, n_pred, n_truth)
    if n_pred and n_truth:
        rows, cols = linear_sum_assignment(-iou)
        ok = iou[rows, cols] >= iou_threshold
        rows, cols = rows[ok].astype(np.int64), cols[ok].astype(np.int64)
    else:
        rows = cols = np.zeros(0, np.int64)
    if pred_distance is not None and truth_distance is not None:
        err = np.abs(np.asarray(pred_distance)[rows] - np.asarray(truth_distance)[cols])
    else:
        err = np.full(len(rows), np.nan)
    return FrameScore(n_pred, n_truth, rows, cols, iou[rows, cols], err.astype(np.float64))


@dataclass(slots=True)
class SegmentationScore:
    """Totals over many frames."""

    frames: list[FrameScore] = field(default_factory=list)

    def add(self, score: FrameScore) -> None:
        self.frames.append(score)

    @property
    def n_truth(self) -> int:
        return sum(f.n_truth for f in self.frames)

    @property
    def n_pred(self) -> int:
        return sum(f.n_pred for f in self.frames)

    @property
    def n_matched(self) -> int:
        return sum(len(f.matched_pred) for f in self.frames)

    @property
    def recall(self) -> float:
        return self.n_matched / max(1, self.n_truth)

    @property
    def false_positive_rate(self) -> float:
        """Unmatched regions as a fraction of all regions."""
        return (self.n_pred - self.n_matched) / max(1, self.n_pred)

    def distance_errors(self) -> NDArray[np.float64]:
        errs = [f.distance_error_m for f in self.frames]
        e = np.concatenate(errs) if errs else np.zeros(0)
        return e[np.isfinite(e)]

    def summary(self) -> dict[str, Any]:
        e = self.distance_errors()
        return {
            "frames": len(self.frames), "objects": self.n_truth, "regions": self.n_pred,
            "recall": self.recall, "false_positive_rate": self.false_positive_rate,
            "distance_error_median_m": float(np.median(e)) if len(e) else float("nan"),
            "distance_error_p95_m": float(np.percentile(e, 95)) if len(e) else float("nan"),
        }
