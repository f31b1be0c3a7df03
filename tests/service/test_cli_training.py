"""Errors that help: a build that keeps no crop, and the train extra missing."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from service.cli import main

ROOT = Path(__file__).resolve().parents[2]
PHOTOS = ROOT / "segmentation" / "synthetic" / "photos" / "fruits360_subset" / "Training"
MODEL = ROOT / "models" / "default" / "model.onnx"
HINT = "pip install 'rgbd-detect[train]' (or `make test` in a checkout)"


def _outlines(root: Path, per_class: int = 3) -> Path:
    for cls in ("banana", "lemon"):
        (root / cls).mkdir(parents=True)
        for f in sorted((PHOTOS / cls).iterdir())[:per_class]:
            shutil.copy2(f, root / cls / f.name)
    return root


def test_build_that_keeps_nothing_fails_with_the_fix(tmp_path: Path,
                                                     capsys: pytest.CaptureFixture[str]) -> None:
    raw = _outlines(tmp_path / "raw")
    assert main(["dataset", "build", str(raw), str(tmp_path / "out"), "--quiet"]) == 1
    cap = capsys.readouterr()
    assert "kept 0 of 6" in cap.out
    lines = cap.err.strip().splitlines()
    assert len(lines) == 1
    assert lines[0].startswith("rgbd-detect dataset: error: no crop could be made from 6 photos "
                               "(no region found: 6)")
    assert "--thicken-dark-px 2" in lines[0]
    assert main(["dataset", "build", str(raw), str(tmp_path / "out"), "--quiet",
                 "--thicken-dark-px", "2"]) == 0
    assert "kept 6 of 6" in capsys.readouterr().out


def _run_without(modules: tuple[str, ...], *argv: str) -> subprocess.CompletedProcess[str]:
    """The CLI in a fresh interpreter where importing ``modules`` fails, as if not installed."""
    code = ("import sys\n"
            f"for name in {modules!r}:\n"
            "    sys.modules[name] = None  # import raises ModuleNotFoundError\n"
            "from service.cli import main\n"
            "sys.exit(main(sys.argv[1:]))\n")
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.run([sys.executable, "-c", code, *argv], capture_output=True, text=True,
                          env=env, cwd=ROOT, timeout=120, check=False)


@pytest.mark.parametrize("command", ["train", "export"])
def test_train_and_export_without_torch_name_the_extra(tmp_path: Path, command: str) -> None:
    args = (["train", str(tmp_path / "data"), "--out", str(tmp_path / "run")]
            if command == "train" else ["export", str(tmp_path / "best.pt")])
    res = _run_without(("torch",), *args)
    assert res.returncode == 1
    assert "Traceback" not in res.stderr
    assert res.stderr.strip() == (f"rgbd-detect {command}: error: torch is not installed: "
                                  f"`{command}` needs the train extra: {HINT}")
    assert not (tmp_path / "run").exists()


def test_evaluate_needs_no_torch_but_its_pictures_need_the_extra(tmp_path: Path) -> None:
    data = tmp_path / "data" / "banana"
    data.mkdir(parents=True)
    img = np.full((64, 64, 3), 255, np.uint8)
    cv2.ellipse(img, (32, 32), (25, 10), 30, 0, 360, (0, 0, 0), 2)
    cv2.imwrite(str(data / "b.png"), img)
    args = ("evaluate", str(MODEL), str(tmp_path / "data"), "--out", str(tmp_path / "ev"))
    ok = _run_without(("torch",), *args)
    assert ok.returncode == 0, ok.stderr
    assert "evaluate: accuracy" in ok.stdout and (tmp_path / "ev" / "metrics.json").is_file()
    res = _run_without(("torch", "matplotlib"), *args[:-1], str(tmp_path / "ev2"))
    assert res.returncode == 1 and "Traceback" not in res.stderr
    assert res.stderr.strip() == ("rgbd-detect evaluate: error: matplotlib is not installed: "
                                  f"`evaluate` needs the train extra: {HINT}")
