"""The one error hierarchy of rgbd-detect.

Every error the project raises on purpose derives from :class:`RgbdDetectError`, so a
caller (the service loop, the CLI) can catch the project's errors without catching
programming errors.  Messages name the field, what arrived and what is accepted.
"""

from __future__ import annotations

__all__ = [
    "ConfigError",
    "FormatError",
    "OutputError",
    "RgbdDetectError",
    "SegmentationError",
    "ValidationError",
    "describe",
]


class RgbdDetectError(Exception):
    """Root of every error raised by rgbd-detect."""


class ValidationError(RgbdDetectError, ValueError):
    """A value does not satisfy its contract (shape, dtype, range)."""

    def __init__(self, field: str, got: object, accepted: str) -> None:
        self.field = field
        self.got = got
        self.accepted = accepted
        super().__init__(f"{field}: got {got}; accepted: {accepted}")


class FormatError(RgbdDetectError):
    """A file or message could not be decoded."""


class ConfigError(RgbdDetectError):
    """A configuration file or option is invalid."""


class OutputError(RgbdDetectError, OSError):
    """An output file or folder could not be written (still an ``OSError`` for callers that
    retry on those)."""


class SegmentationError(RgbdDetectError):
    """Segmentation could not run on the given input."""


def describe(value: object) -> str:
    """A short human description of ``value`` for error messages (shape and dtype of arrays)."""
    shape = getattr(value, "shape", None)
    dtype = getattr(value, "dtype", None)
    if shape is not None and dtype is not None:
        return f"array of shape {tuple(shape)} and dtype {dtype}"
    text = repr(value)
    return text if len(text) <= 80 else text[:77] + "..."
