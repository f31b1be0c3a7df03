"""Export a trained network to an rgbd-detect ONNX file (imports torch and onnx).

:func:`export_onnx` traces the network (opset 17, dynamic batch), embeds the metadata,
runs ``onnx.checker.check_model(full_check=True)``, compares onnxruntime's output with
torch's on fixed inputs and only then writes the file, atomically.  A file that fails a
check is never written.
"""

from __future__ import annotations

import os
import tempfile
import warnings
from pathlib import Path

import numpy as np
import onnx
import torch

from models.metadata import INPUT_NAME, OUTPUT_NAME, ModelError, ModelMetadata
from models.nets import ClassifierNet
from segmentation.core.settings import atomic_write_bytes

__all__ = ["OPSET", "PARITY_TOLERANCE", "export_onnx", "onnx_bytes", "parity_inputs"]

OPSET = 17
#: the largest absolute difference allowed between torch and onnxruntime probabilities
PARITY_TOLERANCE = 1e-4


def parity_inputs(input_size: int, *, n: int = 4, seed: int = 1234) -> np.ndarray:
    """Fixed (n, 3, S, S) float32 inputs for the parity check (normalised-pixel range)."""
    rng = np.random.default_rng(seed)
    return rng.normal(0.0, 1.0, (n, 3, input_size, input_size)).astype(np.float32)


def onnx_bytes(model: ClassifierNet, meta: ModelMetadata) -> bytes:
    """The serialised ONNX model with ``meta`` embedded (no checks; see :func:`export_onnx`)."""
    model = model.eval()
    size = meta.input_size
    if size != model.input_size or meta.num_outputs != model.num_classes:
        raise ModelError(f"metadata ({meta.num_outputs} outputs, {size} px) does not match the "
                         f"network ({model.num_classes} outputs, {model.input_size} px)")
    dummy = torch.zeros(1, 3, size, size)
    with tempfile.TemporaryDirectory(prefix="rgbd-export-") as tmp, warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the TorchScript exporter's deprecation notices
        traced = Path(tmp) / "traced.onnx"
        # the TorchScript exporter (dynamo=False): offline, deterministic, single-file output
        torch.onnx.export(
            model, (dummy,), traced, dynamo=False, opset_version=OPSET,
            input_names=[INPUT_NAME], output_names=[OUTPUT_NAME],
            dynamic_axes={INPUT_NAME: {0: "batch"}, OUTPUT_NAME: {0: "batch"}},
            do_constant_folding=True)
        proto = onnx.load_from_string(traced.read_bytes())
    del proto.metadata_props[:]
    for key, value in sorted(meta.to_props().items()):
        entry = proto.metadata_props.add()
        entry.key, entry.value = key, value
    proto.producer_name = "rgbd-detect"
    proto.producer_version = meta.software_version
    proto.doc_string = (f"rgbd-detect {meta.arch} crop classifier: {', '.join(meta.class_names)}; "
                        f"input {size}x{size} {meta.channel_order.value}")
    return bytes(proto.SerializeToString())


def _check(data: bytes, model: ClassifierNet, meta: ModelMetadata) -> float:
    import onnxruntime as ort

    try:
        onnx.checker.check_model(onnx.load_from_string(data), full_check=True)
    except (onnx.checker.ValidationError, onnx.shape_inference.InferenceError) as err:
        raise ModelError(f"exported model fails onnx.checker: {err}") from err
    x = parity_inputs(meta.input_size)
    with torch.no_grad():
        expected = model.eval()(torch.from_numpy(x)).numpy()
    opts = ort.SessionOptions()
    opts.log_severity_level = 3
    session = ort.InferenceSession(data, sess_options=opts, providers=["CPUExecutionProvider"])
    got = np.concatenate([session.run(None, {INPUT_NAME: x[:1]})[0],
                          session.run(None, {INPUT_NAME: x[1:]})[0]])
    diff = float(np.max(np.abs(got - expected)))
    if not diff <= PARITY_TOLERANCE:
        raise ModelError(f"exported model differs from torch by {diff:.3g} "
                         f"(allowed {PARITY_TOLERANCE:g}); not written")
    return diff


def export_onnx(model: ClassifierNet, meta: ModelMetadata,
                path: str | os.PathLike[str]) -> float:
    """Check and write ``model`` with ``meta`` to ``path``; returns the parity max abs diff.

    Raises ModelError (and writes nothing) when onnx.checker or the parity check fails.
    """
    data = onnx_bytes(model, meta)
    diff = _check(data, model, meta)
    atomic_write_bytes(Path(path), data)
    return diff
