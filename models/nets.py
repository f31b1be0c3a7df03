"""The CNNs, built by name (imports torch: training and export only, never the service).

Both networks end in a softmax, so the exported ONNX file outputs probabilities; training
uses :meth:`logits` with a cross-entropy loss for numerical stability.
"""

from __future__ import annotations

import torch
from torch import nn

from models.archs import ARCH_SPECS, Arch, parse_arch
from segmentation.core.errors import ValidationError

__all__ = ["ClassifierNet", "FastNet", "SeedNet", "build", "count_parameters"]


class ClassifierNet(nn.Module):
    """A feature extractor and a head; ``forward`` gives probabilities, ``logits`` the scores.

    ``num_classes`` counts the outputs: an open-set model's last one is ``unknown``."""

    arch: Arch

    def __init__(self, num_classes: int) -> None:
        super().__init__()
        if num_classes < 2:
            raise ValidationError("num_classes", num_classes, ">= 2")
        self.num_classes = num_classes
        self.input_size = ARCH_SPECS[self.arch].input_size
        #: softmax temperature of :meth:`forward` (calibration; 1 while training); a plain
        #: attribute, not a weight, so the export folds it in as a constant
        self.temperature = 1.0

    def logits(self, x: torch.Tensor) -> torch.Tensor:
        raise NotImplementedError

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        logits = self.logits(x)
        if self.temperature != 1.0:
            logits = logits / self.temperature
        return torch.softmax(logits, dim=1)


class SeedNet(ClassifierNet):
    """The original: conv3x3 16/32/64 (valid padding, as Keras), each ReLU + maxpool 2x2;
    flatten; dense 512 + ReLU; dense N; softmax.  220x220 input."""

    arch = Arch.SEED

    def __init__(self, num_classes: int) -> None:
        super().__init__(num_classes)
        layers: list[nn.Module] = []
        c_in, side = 3, self.input_size
        for c_out in (16, 32, 64):
            layers += [nn.Conv2d(c_in, c_out, 3), nn.ReLU(inplace=True), nn.MaxPool2d(2)]
            c_in, side = c_out, (side - 2) // 2
        self.features = nn.Sequential(*layers)
        self.head = nn.Sequential(nn.Flatten(), nn.Linear(c_in * side * side, 512),
                                  nn.ReLU(inplace=True), nn.Linear(512, num_classes))

    def logits(self, x: torch.Tensor) -> torch.Tensor:
        return self.head(self.features(x))  # type: ignore[no-any-return]


def _conv_bn(c_in: int, c_out: int, *, stride: int = 1) -> list[nn.Module]:
    return [nn.Conv2d(c_in, c_out, 3, stride=stride, padding=1, bias=False),
            nn.BatchNorm2d(c_out), nn.ReLU(inplace=True)]


class FastNet(ClassifierNet):
    """The CPU default: 64x64 input; conv3x3+BN+ReLU blocks of 16/32/64/128 channels with
    2x2 max-pooling between them (64 -> 8 px), a second 128-channel conv, global average
    pooling, dropout and one dense layer.  About 0.24 M parameters, ~25 M MACs per crop."""

    arch = Arch.FAST

    def __init__(self, num_classes: int, *, dropout: float = 0.2) -> None:
        super().__init__(num_classes)
        self.features = nn.Sequential(
            *_conv_bn(3, 16), nn.MaxPool2d(2),
            *_conv_bn(16, 32), nn.MaxPool2d(2),
            *_conv_bn(32, 64), nn.MaxPool2d(2),
            *_conv_bn(64, 128), *_conv_bn(128, 128),
            nn.AdaptiveAvgPool2d(1), nn.Flatten())
        self.head = nn.Sequential(nn.Dropout(dropout), nn.Linear(128, num_classes))
        for m in self.modules():
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")

    def logits(self, x: torch.Tensor) -> torch.Tensor:
        return self.head(self.features(x))  # type: ignore[no-any-return]


def build(arch: str | Arch, num_classes: int) -> ClassifierNet:
    """A freshly initialised network of architecture ``arch`` (uses torch's global RNG)."""
    a = parse_arch(arch)
    return SeedNet(num_classes) if a is Arch.SEED else FastNet(num_classes)


def count_parameters(model: nn.Module) -> int:
    """Number of trainable parameters."""
    return sum(p.numel() for p in model.parameters() if p.requires_grad)
