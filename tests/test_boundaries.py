"""The rooms' boundaries, read from the source (no import needed, so it runs everywhere):

- Zenoh is imported only in the network room, ``service/net/``;
- Intel's RealSense SDK only in ``service/camera/realsense.py``;
- torch (and onnx, the export's checker) only in ``training/`` and in ``models/``' network
  definitions and export (``models/nets.py``, ``models/export.py``);
- the packages import one way: ``segmentation`` <- ``models`` <- ``training`` <- ``service``
  (``segmentation`` imports no other package of ours), and ``segmentation/core/`` imports
  nothing of ours outside itself.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("segmentation", "models", "training", "service")
#: which of our packages each package may import (besides itself)
MAY_IMPORT = {"segmentation": set(), "models": {"segmentation"},
              "training": {"segmentation", "models"},
              "service": {"segmentation", "models", "training"}}
ZENOH_ROOM = "service/net/"
TORCH_FILES = ("models/nets.py", "models/export.py")
REALSENSE_FILE = "service/camera/realsense.py"


def imported(path: Path) -> set[str]:
    """Top-level dotted names ``path`` imports (absolute imports, at any depth in the file)."""
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    out: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            out.add(node.module)
    return out


def sources() -> list[tuple[str, set[str]]]:
    files = sorted(p for pkg in PACKAGES for p in (ROOT / pkg).rglob("*.py"))
    assert len(files) > 100
    return [(p.relative_to(ROOT).as_posix(), imported(p)) for p in files]


SOURCES = sources()


def _top(name: str) -> str:
    return name.split(".", 1)[0]


def test_zenoh_only_in_the_network_room() -> None:
    crossing = [f for f, names in SOURCES
                if any(_top(n) == "zenoh" for n in names) and not f.startswith(ZENOH_ROOM)]
    assert not crossing, f"zenoh imported outside {ZENOH_ROOM}: {crossing}"
    assert any(f.startswith(ZENOH_ROOM) and any(_top(n) == "zenoh" for n in names)
               for f, names in SOURCES)  # the room does speak Zenoh


def test_the_realsense_sdk_only_in_its_module() -> None:
    users = [f for f, names in SOURCES if any(_top(n) == "pyrealsense2" for n in names)]
    assert users == [REALSENSE_FILE], f"pyrealsense2 imported outside {REALSENSE_FILE}: {users}"


@pytest.mark.parametrize("lib", ["torch", "onnx"])
def test_torch_only_in_training_and_the_models_export(lib: str) -> None:
    crossing = [f for f, names in SOURCES if any(_top(n) == lib for n in names)
                and not f.startswith("training/") and f not in TORCH_FILES]
    assert not crossing, f"{lib} imported outside training/ and {TORCH_FILES}: {crossing}"


def test_packages_import_one_way() -> None:
    crossing = []
    for f, names in SOURCES:
        pkg = _top(f.replace("/", "."))
        ours = {_top(n) for n in names} & set(PACKAGES)
        bad = ours - MAY_IMPORT[pkg] - {pkg}
        if bad:
            crossing.append((f, sorted(bad)))
    assert not crossing, f"imports against segmentation <- models <- training <- service: {crossing}"


def test_the_shared_base_imports_nothing_of_ours_outside_it() -> None:
    crossing = [(f, sorted(n for n in names if _top(n) in PACKAGES
                           and not n.startswith("segmentation.core")))
                for f, names in SOURCES if f.startswith("segmentation/core/")]
    crossing = [c for c in crossing if c[1]]
    assert not crossing, f"segmentation/core imports: {crossing}"


def test_the_checker_sees_a_crossing(tmp_path: Path) -> None:
    bad = tmp_path / "node.py"
    bad.write_text("import os\nif True:\n    from zenoh import Config\nfrom service.net import wire\n")
    assert {"os", "zenoh", "service.net"} <= imported(bad)
