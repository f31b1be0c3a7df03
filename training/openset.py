"""Open-set calibration and figures: temperature scaling, the rejection threshold for a
stated false-accept rate, and the held-out open-set metrics (numpy; no torch).

The network has an ``unknown`` output learned from negative crops.  On the validation side
(known crops and negatives) one temperature ``T`` is fitted so that ``softmax(logits / T)``
minimises the negative log-likelihood (Guo et al. 2017, "On calibration of modern neural
networks").  The threshold is then the smallest calibrated best-class probability that lets
at most the target share of validation negatives through (every source weighted alike, so
one hard photo cut into many crops does not set it alone), and never below a floor.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

__all__ = ["best_known", "choose_threshold", "fit_temperature", "open_set_metrics", "softmax",
           "source_weights"]

_LOG_T_RANGE = (-3.0, 3.0)  # temperatures searched: e^-3 to e^3
_GRID = 121


def softmax(logits: NDArray[np.floating[Any]], temperature: float = 1.0) -> NDArray[np.float64]:
    z = np.asarray(logits, np.float64) / temperature
    z -= z.max(axis=1, keepdims=True)
    e = np.exp(z)
    out: NDArray[np.float64] = e / e.sum(axis=1, keepdims=True)
    return out


def _nll(logits: NDArray[np.float64], labels: NDArray[np.int64], t: float) -> float:
    z = logits / t
    z = z - z.max(axis=1, keepdims=True)
    log_p = z - np.log(np.exp(z).sum(axis=1, keepdims=True))
    return float(-log_p[np.arange(len(labels)), labels].mean())


def fit_temperature(logits: NDArray[np.floating[Any]], labels: NDArray[np.int64]) -> float:
    """The temperature minimising the NLL of ``labels`` (n,) under ``logits`` (n, K): a grid
    over log T, refined once around the best point; 1.0 for no data."""
    if len(labels) == 0:
        return 1.0
    z = np.asarray(logits, np.float64)
    y = np.asarray(labels, np.int64)
    grid = np.linspace(*_LOG_T_RANGE, _GRID)
    best = grid[int(np.argmin([_nll(z, y, float(np.exp(g))) for g in grid]))]
    step = grid[1] - grid[0]
    fine = np.linspace(best - step, best + step, 41)
    return float(np.exp(fine[int(np.argmin([_nll(z, y, float(np.exp(g))) for g in fine]))]))


def source_weights(sources: Sequence[str]) -> NDArray[np.float64]:
    """Weights (summing to 1) that give every source the same total: a photo cut into 40
    crops counts as much as one texture."""
    names, inverse, counts = np.unique(np.asarray(sources), return_inverse=True,
                                       return_counts=True)
    out: NDArray[np.float64] = 1.0 / (counts[inverse] * len(names))
    return out


def choose_threshold(negative_confidence: NDArray[np.floating[Any]], *, false_accept_rate: float,
                     floor: float, weights: NDArray[np.floating[Any]] | None = None) -> float:
    """The rejection threshold: the smallest value that lets at most ``false_accept_rate`` of
    the negatives (their calibrated best known-class probabilities) through, at least
    ``floor``.  With ``weights`` (summing to 1) the share is weighted (see
    :func:`source_weights`), else every crop counts alike."""
    conf = np.asarray(negative_confidence, np.float64)
    if len(conf) == 0:
        return float(floor)
    w = (np.full(len(conf), 1.0 / len(conf)) if weights is None
         else np.asarray(weights, np.float64) / float(np.sum(weights)))
    order = np.argsort(-conf, kind="stable")
    conf, w = conf[order], w[order]
    # accepted at t = the crops with conf >= t; the weight let through grows as t falls
    through = np.cumsum(w)
    over = np.flatnonzero(through > false_accept_rate + 1e-12)
    if len(over) == 0:
        return float(floor)
    # t just above the first crop whose admission would pass the target
    return float(min(1.0, max(floor, np.nextafter(conf[over[0]], np.inf))))


def open_set_metrics(known_conf: NDArray[np.floating[Any]], known_correct: NDArray[np.bool_],
                     negative_conf: NDArray[np.floating[Any]], threshold: float,
                     ) -> dict[str, Any]:
    """Held-out figures at ``threshold``: accuracy on the known crops counting a rejection as
    a mistake, the share of known crops accepted, and the false-accept rate on negatives."""
    kc = np.asarray(known_conf, np.float64)
    neg = np.asarray(negative_conf, np.float64)
    accepted = kc >= threshold
    return {
        "threshold": float(threshold),
        "known_n": len(kc),
        "known_accuracy": float((accepted & known_correct).mean()) if len(kc) else 0.0,
        "known_accepted_rate": float(accepted.mean()) if len(kc) else 0.0,
        "negatives_n": len(neg),
        "false_accept_rate": float((neg >= threshold).mean()) if len(neg) else 0.0,
    }


def best_known(probabilities: NDArray[np.floating[Any]], num_classes: int,
               ) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
    """Best known class and its probability per row of (n, outputs) ``probabilities``."""
    p = np.asarray(probabilities, np.float64)[:, :num_classes]
    best = p.argmax(axis=1).astype(np.int64) if len(p) else np.zeros(0, np.int64)
    return best, p[np.arange(len(p)), best] if len(p) else np.zeros(0)

