"""The classifier's confidence flag, shared by ``serve`` and ``evaluate``.

``--min-confidence P`` (a fraction, 0 to 1) sets ``args.min_confidence``; the old spelling
``--predict-percent`` still does, hidden from ``--help``, with a one-line deprecation warning.
"""

from __future__ import annotations

import argparse
import logging
from collections.abc import Sequence
from typing import Any

__all__ = ["add_min_confidence_flag"]

log = logging.getLogger("rgbd_detect.cli")  # not the root logger: serve configures that later

_OLD_FLAG = "--predict-percent"
_NEW_FLAG = "--min-confidence"


class _DeprecatedFlag(argparse.Action):
    def __call__(self, parser: argparse.ArgumentParser, namespace: argparse.Namespace,
                 values: str | Sequence[Any] | None, option_string: str | None = None) -> None:
        log.warning("%s is deprecated; use %s", option_string, _NEW_FLAG)
        setattr(namespace, self.dest, values)


def add_min_confidence_flag(p: argparse.ArgumentParser, *, help: str) -> None:
    """Add ``--min-confidence P`` (``args.min_confidence``, default None) and its old name."""
    p.add_argument(_NEW_FLAG, type=float, default=None, metavar="P", help=help)
    p.add_argument(_OLD_FLAG, type=float, dest="min_confidence", action=_DeprecatedFlag,
                   help=argparse.SUPPRESS)
