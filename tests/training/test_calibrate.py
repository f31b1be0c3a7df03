"""The open-set end of a run on a real (tiny) network: calibration and its warning."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from models.archs import ARCH_SPECS, Arch  # noqa: E402
from models.nets import build  # noqa: E402
from training.calibrate import calibrate  # noqa: E402
from training.config import TrainConfig  # noqa: E402
from training.trainset import TrainData  # noqa: E402

pytestmark = pytest.mark.train


class _Index:
    classes = ("a", "b")


def _data(val_y: np.ndarray) -> TrainData:
    rng = np.random.default_rng(0)
    x = rng.normal(0, 1, (len(val_y), 3, 64, 64)).astype(np.float32)
    empty = np.zeros((0, 3, 64, 64), np.float32)
    none: Any = None
    return TrainData(_Index(), none, "", ARCH_SPECS[Arch.FAST], (), np.zeros(0, np.int64),  # type: ignore[arg-type]
                     x, val_y, empty, np.zeros(0, np.int64), (), (), (),
                     {"train": 0, "val": int((val_y == 2).sum()), "test": 0},
                     tuple(f"texture/{i}" for i in range(int((val_y == 2).sum()))))


def test_a_model_that_rejects_its_own_classes_is_warned_about() -> None:
    torch.manual_seed(0)
    model = build(Arch.FAST, 3)
    with torch.no_grad():  # every crop scores the unknown output highest
        model.head[1].weight.zero_()
        model.head[1].bias.copy_(torch.tensor([0.0, 0.0, 5.0]))
    val_y = np.array([0, 1, 0, 1, 2, 2, 2, 2], np.int64)
    out = calibrate(model, _data(val_y), TrainConfig())
    assert out["threshold"] >= 0.5 and out["val"]["known_accepted_rate"] == 0.0
    assert "rejects 100% of the validation crops" in out["val"]["warning"]


def test_a_model_that_tells_its_classes_apart_gets_no_warning() -> None:
    torch.manual_seed(0)
    model = build(Arch.FAST, 3)
    with torch.no_grad():  # the bias alone decides: class 0 for every crop, sure of it
        model.head[1].weight.zero_()
        model.head[1].bias.copy_(torch.tensor([8.0, 0.0, 0.0]))
    # no validation negatives: the threshold is the floor, every crop of class 0 passes it
    out = calibrate(model, _data(np.array([0, 0, 0, 0], np.int64)), TrainConfig())
    assert out["val"]["known_accepted_rate"] == 1.0 and "warning" not in out["val"]
