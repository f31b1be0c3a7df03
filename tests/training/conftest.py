"""Small real image folders written to tmp_path: dark shapes on a light background."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np
import pytest

SHAPES = ("circle", "square", "triangle")


def draw(shape: str, side: int, rng: np.random.Generator) -> np.ndarray:
    """A BGR photo of one dark filled ``shape`` on a light, slightly noisy background."""
    img = np.full((side, side, 3), 235, np.uint8)
    img = np.clip(img + rng.normal(0, 3, img.shape), 0, 255).astype(np.uint8)
    c = side / 2 + rng.uniform(-side / 10, side / 10, 2)
    r = side * rng.uniform(0.22, 0.3)
    color = tuple(int(v) for v in rng.integers(0, 90, 3))
    if shape == "circle":
        cv2.circle(img, (int(c[0]), int(c[1])), int(r), color, -1)
    elif shape == "square":
        cv2.rectangle(img, (int(c[0] - r), int(c[1] - r)), (int(c[0] + r), int(c[1] + r)), color, -1)
    else:
        pts = np.array([[c[0], c[1] - r], [c[0] - r, c[1] + r], [c[0] + r, c[1] + r]], np.int32)
        cv2.fillPoly(img, [pts], color)
    return img


def write_shapes(root: Path, *, per_class: int = 8, side: int = 72, seed: int = 0,
                 classes: tuple[str, ...] = SHAPES, ext: str = ".png") -> Path:
    rng = np.random.default_rng(seed)
    for cls in classes:
        (root / cls).mkdir(parents=True, exist_ok=True)
        for i in range(per_class):
            img = draw(cls, side, rng)
            if i % 3 == 2:  # some grayscale files too
                img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
            cv2.imwrite(str(root / cls / f"{cls}_{i}{ext}"), img)
    return root


@pytest.fixture
def shapes_dir(tmp_path: Path) -> Callable[..., Path]:
    def make(name: str = "shapes", **kw: object) -> Path:
        return write_shapes(tmp_path / name, **kw)  # type: ignore[arg-type]
    return make
