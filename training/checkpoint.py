"""Training checkpoints: written atomically, read back with ``weights_only`` torch loading,
and exported to ONNX on their own (``rgbd-detect export CHECKPOINT``)."""

from __future__ import annotations

import io
import os
from pathlib import Path
from typing import Any

import torch

from models.archs import ARCH_SPECS, Arch, parse_arch
from models.export import export_onnx
from models.metadata import ModelError, ModelMetadata, OpenSet
from models.nets import ClassifierNet, build
from segmentation.core.settings import atomic_write_bytes

__all__ = ["CHECKPOINT_FORMAT", "export_checkpoint", "load_checkpoint", "metadata_for",
           "model_from_checkpoint", "save_checkpoint"]

CHECKPOINT_FORMAT = "rgbd-detect-checkpoint/1"


def save_checkpoint(path: str | os.PathLike[str], state: dict[str, Any]) -> None:
    """Write ``state`` (plus the format marker) to ``path`` atomically."""
    buf = io.BytesIO()
    torch.save({**state, "format": CHECKPOINT_FORMAT}, buf)
    atomic_write_bytes(path, buf.getvalue())


def load_checkpoint(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Read a checkpoint; ModelError for a missing, unreadable or foreign file."""
    p = Path(path)
    if not p.is_file():
        raise ModelError(f"checkpoint {p}: not found")
    try:
        state = torch.load(p, map_location="cpu", weights_only=True)
    except Exception as err:  # torch raises many types (pickle, zip, runtime) for bad files
        raise ModelError(f"checkpoint {p}: not a readable torch checkpoint ({err})") from err
    if not isinstance(state, dict) or state.get("format") != CHECKPOINT_FORMAT:
        raise ModelError(f"checkpoint {p}: not an rgbd-detect checkpoint ({CHECKPOINT_FORMAT})")
    return state


def _open_set(state: dict[str, Any]) -> OpenSet | None:
    table = state.get("open_set")
    return OpenSet(**{k: table[k] for k in ("temperature", "threshold", "false_accept_rate")}) \
        if table else None


def model_from_checkpoint(state: dict[str, Any]) -> ClassifierNet:
    """The network of a checkpoint with its weights (and, for an open-set run, its ``unknown``
    output and calibrated temperature), in eval mode."""
    outputs = len(state["classes"]) + int(bool(state.get("unknown_output")))
    model = build(parse_arch(state["arch"]), outputs)
    model.load_state_dict(state["model"])
    if (open_set := _open_set(state)) is not None:
        model.temperature = open_set.temperature
    return model.eval()


def metadata_for(state: dict[str, Any]) -> ModelMetadata:
    """The ONNX metadata of a checkpoint (held-out test metrics when it has them)."""
    arch = parse_arch(state["arch"])
    spec = ARCH_SPECS[Arch(arch)]
    if state.get("unknown_output") and not state.get("open_set"):
        raise ModelError("checkpoint: an open-set network not calibrated yet (its run stopped "
                         "before the end); finish it with `rgbd-detect train ... --resume`")
    metrics = state.get("test_metrics") or state.get("val_metrics") or {}
    return ModelMetadata(arch=arch.value, class_names=tuple(state["classes"]),
                         input_size=spec.input_size, channel_order=spec.channel_order,
                         mean=spec.mean, std=spec.std, training_config=state.get("config", {}),
                         dataset_fingerprint=state.get("fingerprint", ""),
                         metrics={k: v for k, v in metrics.items() if k != "confusion"},
                         open_set=_open_set(state))


def export_checkpoint(path: str | os.PathLike[str], out: str | os.PathLike[str]) -> float:
    """Export a checkpoint's weights to an ONNX file at ``out``; the parity max abs diff."""
    state = load_checkpoint(path)
    return export_onnx(model_from_checkpoint(state), metadata_for(state), out)
