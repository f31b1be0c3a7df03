"""The ``rgbd-detect`` entry point: a closed pipe, an unknown flag, the docs its help cites."""

from __future__ import annotations

import argparse
import re
import subprocess
import sys
from collections.abc import Iterator

import pytest

from service.cli import EXIT_BROKEN_PIPE, build_parser, main
from tests.conftest import DESK_DIR
from tests.service.conftest import ROOT

SEGMENT = ["segment", "--color", str(DESK_DIR / "1.png"), "--depth", str(DESK_DIR / "1_depth.png"),
           "--intrinsics", "520.9,521.0,325.1,249.7", "--depth-unit", "tum"]
DOCS_PATH = re.compile(r"docs/[\w./-]*\w")  # a docs/ path in a help text, without a full stop


def test_a_closed_pipe_ends_quietly_without_a_traceback() -> None:
    """``rgbd-detect segment ... | head`` with head gone before the table is written."""
    proc = subprocess.Popen([sys.executable, "-m", "service", *SEGMENT], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert proc.stdout is not None and proc.stderr is not None
    proc.stdout.close()  # the reader leaves before the command prints (it is still importing)
    err = proc.stderr.read()
    assert proc.wait(timeout=120) == EXIT_BROKEN_PIPE
    assert "Traceback" not in err and "BrokenPipeError" not in err, err
    assert err.strip().splitlines()[-1] == ("rgbd-detect segment: output closed before the end "
                                            "(broken pipe); stopped"), err


@pytest.mark.parametrize(("name", "command"), [
    ("segment", SEGMENT),
    ("dataset capture", ["dataset", "capture", "rec", "--label", "a", "--out", "d"]),
    ("calibrate", ["calibrate", "x.png", "--board", "9x6", "--square", "0.025"])])
def test_an_unknown_flag_shows_the_subcommands_usage(name: str, command: list[str],
                                                     capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit, match="2"):
        main([*command, "--no-such-flag"])
    err = capsys.readouterr().err.splitlines()
    assert err[0].startswith(f"usage: rgbd-detect {name} ")
    assert err[-1] == f"rgbd-detect {name}: error: unrecognized arguments: --no-such-flag"


def _parsers(parser: argparse.ArgumentParser) -> Iterator[argparse.ArgumentParser]:
    yield parser
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for sub in dict.fromkeys(action.choices.values()):  # aliases share a parser
                yield from _parsers(sub)


def test_every_docs_path_in_the_help_exists() -> None:
    cited = {m for p in _parsers(build_parser()) for m in DOCS_PATH.findall(p.format_help())}
    assert "docs/ros2.md" in cited  # the search finds what it looks for
    assert sorted(c for c in cited if not (ROOT / c).exists()) == []
