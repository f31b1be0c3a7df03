"""The ``rgbd-detect`` command: one entry point, one module per group of subcommands.

Each module in ``_COMMAND_MODULES`` exposes ``register(subparsers)``, which adds its
subcommands and sets ``handler`` (a function of the parsed namespace returning an exit
code).  Modules import heavy dependencies (torch, zenoh) inside their handlers only, so
``rgbd-detect --help`` stays fast and the runtime never imports torch.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import os
import sys
from collections.abc import Sequence
from importlib import metadata

from segmentation.core.errors import RgbdDetectError

__all__ = ["build_parser", "main"]

_COMMAND_MODULES = (
    "service.cli.segment_cmd",
    "service.cli.demo_cmd",
    "service.cli.service_cmds",
    "service.cli.training_cmds",
    "service.cli.detect_cmd",
    "service.cli.predict_cmd",
    "service.cli.log_cmds",
    "service.cli.calibrate_cmd",
    "service.cli.camera_cmd",
)


def version() -> str:
    try:
        return metadata.version("rgbd-detect")
    except metadata.PackageNotFoundError:
        return "0+unknown"


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="rgbd-detect",
        description="Object detection for RGB-D cameras: depth-aware watershed segmentation, "
        "a small ONNX CNN, 3D measurement, tracking, Zenoh service and spreadsheet logs.",
    )
    parser.add_argument("--version", action="version", version=f"rgbd-detect {version()}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in _COMMAND_MODULES:
        importlib.import_module(name).register(sub)
    return parser


EXIT_BROKEN_PIPE = 141
"""Exit code when the reader of stdout went away (``... | head``): 128 + SIGPIPE, what a
shell reports for a tool the signal stopped, so a pipeline sees it as cut short."""


def _innermost(parser: argparse.ArgumentParser,
               args: argparse.Namespace) -> argparse.ArgumentParser:
    """The (sub)parser of the subcommand ``args`` chose, e.g. ``dataset capture``'s."""
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            chosen = action.choices.get(getattr(args, action.dest, None) or "")
            if isinstance(chosen, argparse.ArgumentParser):
                return _innermost(chosen, args)
    return parser


def _quiet_stdout() -> None:
    """Point stdout at /dev/null, so the interpreter's final flush into a closed pipe does not
    print a second BrokenPipeError at exit."""
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, sys.stdout.fileno())
    os.close(devnull)


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args, unknown = parser.parse_known_args(argv)
    if unknown:  # the subcommand's usage, not the top level's
        _innermost(parser, args).error(f"unrecognized arguments: {' '.join(unknown)}")
    handler = getattr(args, "handler", None)
    if handler is None:
        parser.print_help()
        return 2
    try:
        code = handler(args)
        sys.stdout.flush()  # a closed pipe fails here, inside the handling below
    except RgbdDetectError as err:
        print(f"rgbd-detect {args.command}: error: {err}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:  # `rgbd-detect segment ... | head`: the reader has what it wanted
        _quiet_stdout()
        with contextlib.suppress(OSError):  # one line for whoever reads stderr (may be closed too)
            print(f"rgbd-detect {args.command}: output closed before the end (broken pipe); "
                  "stopped", file=sys.stderr)
        return EXIT_BROKEN_PIPE
    return int(code or 0)


if __name__ == "__main__":
    sys.exit(main())
