"""One frame-source class per recording kind, behind one protocol, and open_recording's errors."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from segmentation.core.errors import FormatError, ValidationError
from segmentation.folder_recording import write_frame_dir, write_recording
from segmentation.registration import DepthModel
from service.recording_sources import (
    BagRecording,
    FolderRecording,
    FrameFolder,
    FrameSource,
    SyntheticRecording,
    TumFolder,
    open_recording,
)

DATA = Path(__file__).parents[1] / "data"
BAG = DATA / "realsense_rosbag" / "single_depth_color_640x480.bag"
DESK = DATA / "slambook_rgbd" / "ch7"
ACCEPTED = r"accepted: a recording folder \(meta.json\), a TUM RGB-D folder .*synthetic\[:SEED\[:FRAMES\]\]"


def _as_source(rec: FrameSource) -> FrameSource:  # mypy checks each class against the protocol
    return rec


@pytest.fixture(scope="module")
def kinds(tmp_path_factory: pytest.TempPathFactory) -> dict[type, Path | str]:
    """A spec of each kind: what open_recording recognises as that class."""
    root = tmp_path_factory.mktemp("kinds")
    frames = list(SyntheticRecording(seed=1, n_frames=2).frames())
    write_recording(root / "ours", frames, fps=10.0)
    write_frame_dir(root / "one", frames[0])
    tum = root / "tum"
    (tum / "rgb").mkdir(parents=True)
    (tum / "depth").mkdir()
    for i in (1, 2):
        (tum / "rgb" / f"{i}.png").write_bytes((DESK / f"{i}.png").read_bytes())
        (tum / "depth" / f"{i}.png").write_bytes((DESK / f"{i}_depth.png").read_bytes())
    (tum / "rgb.txt").write_text("1.00 rgb/1.png\n1.10 rgb/2.png\n")
    (tum / "depth.txt").write_text("1.00 depth/1.png\n1.10 depth/2.png\n")
    return {FolderRecording: root / "ours", FrameFolder: root / "one", TumFolder: tum,
            BagRecording: BAG, SyntheticRecording: "synthetic:1:2"}


@pytest.mark.parametrize("kind", [FolderRecording, FrameFolder, TumFolder, BagRecording,
                                  SyntheticRecording])
def test_each_kind_is_a_frame_source(kinds: dict[type, Path | str], kind: type) -> None:
    rec = _as_source(open_recording(kinds[kind]))
    assert type(rec) is kind and isinstance(rec, FrameSource)
    frames = list(rec.frames(source="cam"))
    assert len(frames) == len(rec) >= 1 and rec.fps > 0 and rec.name
    assert {f.source for f in frames} == {"cam"}


def test_the_classes_open_without_open_recording(kinds: dict[type, Path | str]) -> None:
    ours = kinds[FolderRecording]
    assert isinstance(ours, Path)
    rec = FolderRecording(path=ours, depth_model=DepthModel.RADIAL)
    assert (rec.name, rec.fps, len(rec)) == ("ours", 10.0, 2)
    synthetic = SyntheticRecording(seed=4, n_frames=3)
    assert (synthetic.name, synthetic.fps, len(synthetic)) == ("synthetic seed 4", 15.0, 3)
    assert SyntheticRecording.parse("synthetic:4:3") == synthetic
    assert SyntheticRecording.parse("synthetic") == SyntheticRecording(seed=0, n_frames=150)
    with pytest.raises(TypeError):
        FolderRecording(ours)  # type: ignore[call-arg]  # keyword-only


def test_a_bad_path_or_kind_names_what_arrived_and_what_is_accepted(tmp_path: Path) -> None:
    where = re.escape(str(tmp_path))
    with pytest.raises(FormatError, match=rf"recording {where}/nope: not found; {ACCEPTED}"):
        open_recording(tmp_path / "nope")
    (tmp_path / "notes.txt").write_text("not a recording")
    with pytest.raises(FormatError, match=rf"recording {where}: not a supported kind; {ACCEPTED}"):
        open_recording(tmp_path)
    with pytest.raises(FormatError, match=r"recording 'synthetic:x': accepted: synthetic\[:SEED"):
        open_recording("synthetic:x")
    with pytest.raises(ValidationError, match=r"depth_model: got 'sideways'; accepted: one of z, radial"):
        open_recording("synthetic", depth_model="sideways")
    (tmp_path / "rgb.txt").write_text("1.0 rgb/1.png\n")
    (tmp_path / "depth.txt").write_text("2.0 depth/1.png\n")
    with pytest.raises(FormatError, match=rf"recording {where}: no rgb/depth pair within 20 ms"):
        open_recording(tmp_path)
    (tmp_path / "rgb.txt").write_text("one\n")
    with pytest.raises(FormatError, match=r"rgb.txt: bad line 'one'; accepted: 'timestamp path'"):
        TumFolder(path=tmp_path)
