"""Architecture names and their input contract (no torch here).

The numbers a classifier needs to preprocess crops for an architecture (input size,
channel order, normalisation) live here, so the torch-free inference path and the
training code agree on them.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum

from segmentation.frame import ChannelOrder

__all__ = ["ARCH_SPECS", "Arch", "ArchSpec", "parse_arch"]


class Arch(StrEnum):
    """The CNN architectures, chosen by name (``seed``: the original network, as the ``seed``
    segmentation preset and tracker mode are the original pipeline's; never a random seed)."""

    SEED = "seed"
    """The original network: 220x220 input, three conv3x3+pool blocks, dense 512 (~20 M params)."""
    FAST = "fast"
    """The CPU default: 64x64 input, batch norm, global average pooling (~0.1 M params)."""


@dataclass(frozen=True, slots=True, kw_only=True)
class ArchSpec:
    """Input contract of an architecture."""

    input_size: int
    """Side of the square network input in pixels."""
    channel_order: ChannelOrder
    """Channel order the network expects."""
    mean: tuple[float, float, float]
    """Per-channel mean subtracted after scaling pixels to [0, 1] (in ``channel_order``)."""
    std: tuple[float, float, float]
    """Per-channel divisor applied after the mean (in ``channel_order``)."""


ARCH_SPECS: dict[Arch, ArchSpec] = {
    # the original rescaled pixels by 1/255 and nothing else
    Arch.SEED: ArchSpec(input_size=220, channel_order=ChannelOrder.RGB,
                        mean=(0.0, 0.0, 0.0), std=(1.0, 1.0, 1.0)),
    Arch.FAST: ArchSpec(input_size=64, channel_order=ChannelOrder.RGB,
                        mean=(0.5, 0.5, 0.5), std=(0.25, 0.25, 0.25)),
}


def parse_arch(name: str | Arch) -> Arch:
    """The :class:`Arch` called ``name``; a ValidationError naming the accepted ones otherwise."""
    from segmentation.core.errors import ValidationError

    try:
        return Arch(name)
    except ValueError as err:
        raise ValidationError("arch", repr(name), "one of " + ", ".join(a.value for a in Arch)) from err
