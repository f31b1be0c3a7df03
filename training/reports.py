"""Pictures for people: contact sheets of crops, learning curves, confusion matrices.

Contact sheets use OpenCV only; plots use matplotlib (Agg) imported on first use.  Every
function returns PNG bytes, so callers can write them atomically.
"""

from __future__ import annotations

import io
from collections.abc import Sequence
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from models.preprocess import resize_square
from segmentation import annotate
from segmentation.core.errors import OutputError, describe

__all__ = ["confusion_png", "contact_sheet_png", "encode_png", "learning_curve_png", "open_set_png"]

_FONT = cv2.FONT_HERSHEY_SIMPLEX


def encode_png(image: NDArray[np.uint8]) -> bytes:
    if (png := annotate.encode_png(image)) is None:
        raise OutputError(f"a report image: OpenCV cannot encode {describe(image)} as PNG")
    return png


def _fit(text: str, width: int, scale: float) -> str:
    while text and cv2.getTextSize(text, _FONT, scale, 1)[0][0] > width - 4:
        text = text[:-1]
    return text


def contact_sheet_png(groups: Sequence[tuple[str, Sequence[tuple[NDArray[np.uint8], str]]]], *,
                      thumb: int = 96, cols: int = 12) -> bytes:
    """A PNG grid of thumbnails: one titled block per group, a caption under each crop."""
    cap_h, title_h = 14, 22
    blocks: list[NDArray[np.uint8]] = []
    width = cols * thumb
    for title, items in groups:
        rows = max(1, -(-len(items) // cols))
        block = np.full((title_h + rows * (thumb + cap_h), width, 3), 255, np.uint8)
        cv2.putText(block, _fit(f"{title} ({len(items)})", width, 0.55), (4, 16), _FONT, 0.55,
                    (0, 0, 0), 1, cv2.LINE_AA)
        for k, (img, caption) in enumerate(items):
            r, c = divmod(k, cols)
            y, x = title_h + r * (thumb + cap_h), c * thumb
            block[y:y + thumb, x:x + thumb] = resize_square(img, thumb)
            cv2.putText(block, _fit(caption, thumb, 0.32), (x + 2, y + thumb + 10), _FONT, 0.32,
                        (0, 0, 0), 1, cv2.LINE_AA)
        blocks.append(block)
    if not blocks:
        blocks.append(np.full((title_h, width, 3), 255, np.uint8))
    return encode_png(np.concatenate(blocks, axis=0))


def _figure_png(fig: Any) -> bytes:
    import matplotlib.pyplot as plt

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100, bbox_inches="tight")
    plt.close(fig)
    return buf.getvalue()


def _pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def learning_curve_png(history: Sequence[dict[str, float]], *, title: str = "") -> bytes:
    """Loss and accuracy per epoch, train and validation, as a PNG."""
    plt = _pyplot()
    epochs = [h["epoch"] for h in history]
    fig, (ax_l, ax_a) = plt.subplots(1, 2, figsize=(10, 4))
    for key, style in (("train", "-o"), ("val", "-s")):
        ax_l.plot(epochs, [h[f"{key}_loss"] for h in history], style, label=key, markersize=3)
        ax_a.plot(epochs, [h[f"{key}_accuracy"] for h in history], style, label=key, markersize=3)
    ax_l.set(xlabel="epoch", ylabel="loss", title="loss")
    ax_a.set(xlabel="epoch", ylabel="accuracy", title="accuracy", ylim=(0, 1.02))
    for ax in (ax_l, ax_a):
        ax.grid(alpha=0.3)
        ax.legend()
    if title:
        fig.suptitle(title)
    return _figure_png(fig)


def confusion_png(matrix: NDArray[np.int64], classes: Sequence[str], *, title: str = "") -> bytes:
    """The confusion matrix (rows true, columns predicted) with counts, as a PNG."""
    plt = _pyplot()
    n = len(classes)
    fig, ax = plt.subplots(figsize=(1.2 * n + 2.5, 1.0 * n + 2))
    ax.imshow(matrix, cmap="Blues")
    ax.set_xticks(range(matrix.shape[1]), list(classes) + ["unknown"] * (matrix.shape[1] - n),
                  rotation=45, ha="right")
    ax.set_yticks(range(n), list(classes))
    ax.set(xlabel="predicted", ylabel="true", title=title or "confusion matrix")
    top = max(int(matrix.max()), 1)
    for i in range(matrix.shape[0]):
        for j in range(matrix.shape[1]):
            ax.text(j, i, str(int(matrix[i, j])), ha="center", va="center",
                    color="white" if matrix[i, j] > top / 2 else "black")
    return _figure_png(fig)


def open_set_png(known_conf: NDArray[np.floating[Any]], negative_conf: NDArray[np.floating[Any]],
                 threshold: float, *, title: str = "") -> bytes:
    """Histograms of the best known-class probability of known crops and of negatives, with
    the rejection threshold, as a PNG."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(7, 4))
    bins = np.linspace(0.0, 1.0, 41)
    ax.hist(np.asarray(known_conf), bins=bins, alpha=0.6, label=f"known crops ({len(known_conf)})")
    ax.hist(np.asarray(negative_conf), bins=bins, alpha=0.6,
            label=f"negatives ({len(negative_conf)})")
    ax.axvline(threshold, color="k", linestyle="--", label=f"threshold {threshold:.3f}")
    ax.set(xlabel="best known-class probability (calibrated)", ylabel="crops", yscale="log",
           title=title or "open-set rejection")
    ax.legend()
    ax.grid(alpha=0.3)
    return _figure_png(fig)
