"""Settings files: atomic writes, output folders, TOML round trips and their errors."""

from __future__ import annotations

import os
import stat
from dataclasses import dataclass
from pathlib import Path

import pytest

from segmentation.core.errors import ConfigError, OutputError, RgbdDetectError
from segmentation.core.settings import (
    atomic_write_bytes,
    from_mapping,
    load_toml,
    make_dirs,
    save_toml,
    to_mapping,
)
from service.cli import main


@dataclass(frozen=True, slots=True, kw_only=True)
class _Inner:
    level: int = 1


@dataclass(frozen=True, slots=True, kw_only=True)
class _Outer:
    name: str = "x"
    inner: _Inner = _Inner()


def test_atomic_write_replaces_whole_files_and_keeps_their_mode(tmp_path: Path) -> None:
    p = tmp_path / "deep" / "er" / "f.bin"
    atomic_write_bytes(p, b"one")
    assert p.read_bytes() == b"one" and stat.S_IMODE(p.stat().st_mode) == 0o644
    os.chmod(p, 0o600)
    atomic_write_bytes(p, b"two")
    assert p.read_bytes() == b"two" and stat.S_IMODE(p.stat().st_mode) == 0o600
    assert sorted(x.name for x in p.parent.iterdir()) == ["f.bin"]  # no temp file left


def test_unwritable_outputs_are_output_errors_naming_the_path(tmp_path: Path) -> None:
    blocker = tmp_path / "a_file"
    blocker.write_text("not a folder")
    with pytest.raises(OutputError, match=r"a_file/sub/deeper: cannot create the folder "
                                          r"\(.*a_file is a file\)") as info:
        make_dirs(blocker / "sub" / "deeper")
    assert isinstance(info.value, OSError) and isinstance(info.value, RgbdDetectError)
    with pytest.raises(OutputError, match=r"a_file: cannot create the folder \(.*a_file is a file"):
        save_toml(blocker / "x.toml", {"a": 1})
    folder = tmp_path / "a_folder"
    folder.mkdir()
    with pytest.raises(OutputError, match=r"a_folder: cannot write \("):
        atomic_write_bytes(folder, b"a folder cannot be replaced by a file")
    assert sorted(x.name for x in tmp_path.iterdir()) == ["a_file", "a_folder"]


def test_toml_round_trip_and_unknown_settings(tmp_path: Path) -> None:
    p = tmp_path / "c.toml"
    save_toml(p, to_mapping(_Outer(name="y", inner=_Inner(level=3))))
    assert from_mapping(_Outer, load_toml(p)) == _Outer(name="y", inner=_Inner(level=3))
    with pytest.raises(ConfigError, match=r"inner.levle: unknown setting; accepted: \['level'\]"):
        from_mapping(_Outer, {"inner": {"levle": 2}})
    with pytest.raises(ConfigError, match=r"config file .*nothing.toml: not found"):
        load_toml(tmp_path / "nothing.toml")


def test_demo_into_an_impossible_folder_is_a_clear_error(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    blocker = tmp_path / "runs"
    blocker.write_text("a file where the folder should be")
    assert main(["demo", "--out", str(blocker / "demo"), "--frames", "1"]) == 1
    err = capsys.readouterr().err
    assert (f"rgbd-detect demo: error: {blocker / 'demo' / 'frames'}: cannot create the folder "
            f"({blocker} is a file)") in err
