"""ONNX export: real files, onnx.checker, torch vs onnxruntime parity, refusal to write."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")
onnx = pytest.importorskip("onnx")

from models import export as export_mod  # noqa: E402
from models.archs import ARCH_SPECS, Arch  # noqa: E402
from models.classifier import Classifier  # noqa: E402
from models.metadata import ModelError, ModelMetadata  # noqa: E402
from models.nets import build, count_parameters  # noqa: E402

pytestmark = pytest.mark.train


def _meta(arch: Arch, n: int) -> ModelMetadata:
    s = ARCH_SPECS[arch]
    return ModelMetadata(arch=arch.value, class_names=tuple(f"c{i}" for i in range(n)),
                         input_size=s.input_size, channel_order=s.channel_order, mean=s.mean,
                         std=s.std, training_config={"seed": 3}, dataset_fingerprint="sha256:x",
                         metrics={"accuracy": 0.5})


@pytest.mark.parametrize("arch", [Arch.FAST, Arch.SEED])
def test_export_parity_and_metadata(arch: Arch, tmp_path: Path) -> None:
    torch.manual_seed(0)
    net = build(arch, 3).eval()
    path = tmp_path / f"{arch.value}.onnx"
    diff = export_mod.export_onnx(net, _meta(arch, 3), path)
    assert diff <= export_mod.PARITY_TOLERANCE
    proto = onnx.load(path)
    onnx.checker.check_model(proto, full_check=True)
    assert proto.opset_import[0].version >= 17
    props = {p.key: p.value for p in proto.metadata_props}
    assert props["rgbd_detect.format"] == "rgbd-detect-classifier/1"
    clf = Classifier(path)
    assert clf.metadata == _meta(arch, 3).__class__.from_props(props)
    assert clf.metadata.training_config == {"seed": 3}
    size = ARCH_SPECS[arch].input_size
    x = np.random.default_rng(1).normal(size=(5, 3, size, size)).astype(np.float32)
    with torch.no_grad():
        expected = net(torch.from_numpy(x)).numpy()
    np.testing.assert_allclose(clf.run(x), expected, atol=1e-4)  # dynamic batch of 5
    np.testing.assert_allclose(clf.run(x[:1]), expected[:1], atol=1e-4)
    # the same crop through the shared preprocessing gives the same answer in both
    crops = [np.random.default_rng(2).integers(0, 256, (90, 70, 3), dtype=np.uint8)]
    with torch.no_grad():
        t = net(torch.from_numpy(clf.preprocess(crops))).numpy()
    np.testing.assert_allclose(clf.predict_proba(crops), t, atol=1e-4)


def test_fast_arch_is_small() -> None:
    assert count_parameters(build(Arch.FAST, 4)) < 1_000_000
    assert build(Arch.SEED, 4).input_size == 220


def test_failed_parity_writes_nothing(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(export_mod, "PARITY_TOLERANCE", -1.0)
    path = tmp_path / "model.onnx"
    with pytest.raises(ModelError, match="differs from torch"):
        export_mod.export_onnx(build(Arch.FAST, 2), _meta(Arch.FAST, 2), path)
    assert list(tmp_path.iterdir()) == []


def test_metadata_must_match_network(tmp_path: Path) -> None:
    with pytest.raises(ModelError, match="does not match"):
        export_mod.export_onnx(build(Arch.FAST, 2), _meta(Arch.FAST, 3), tmp_path / "m.onnx")
    assert not (tmp_path / "m.onnx").exists()
