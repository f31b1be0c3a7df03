"""The calibration error: bad or too little calibration input, naming what arrived and what is accepted."""

from __future__ import annotations

from segmentation.core.errors import RgbdDetectError

__all__ = ["CalibrationError"]


class CalibrationError(RgbdDetectError):
    """Calibration cannot run on the given input (images, board views, files)."""

    def __init__(self, what: str, got: object, accepted: str) -> None:
        self.what = what
        self.got = got
        self.accepted = accepted
        super().__init__(f"{what}: got {got}; accepted: {accepted}")
