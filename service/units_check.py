"""Is a depth image plausible for the unit it was read with?

TUM RGB-D depth (value / 5000 m) read as millimetres puts a desk 1.5 m away at 7.5 m, and
segmentation then finds nothing, without any error.  :func:`check_depth_unit` compares the
median of the valid depth with what an RGB-D camera sees and, when it is outside, says which
other linear unit (``m``, ``mm``, ``tum``) would make it plausible.  The CLI prints the hint as
one warning line with the fix (:func:`depth_unit_warning`: the flag or the file to change);
nothing is refused, since an unusual scene can be real.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from segmentation.frame import DepthUnit

__all__ = ["PLAUSIBLE_MEDIAN_M", "DepthUnitHint", "check_depth_unit", "depth_unit_warning"]

PLAUSIBLE_MEDIAN_M = (0.15, 4.0)
"""Median depth (m) of the valid pixels an RGB-D camera plausibly sees, near and far: outside
it the unit is questioned.  Wider warns less on unusual scenes and misses more mixed-up units
(TUM read as mm is caught for scenes from 0.8 m, mm read as TUM only under 0.75 m)."""
_GOOD_MEDIAN_M = math.sqrt(PLAUSIBLE_MEDIAN_M[0] * PLAUSIBLE_MEDIAN_M[1])  # the range's middle
_UNIT_TEXT = {DepthUnit.M: "float metres", DepthUnit.MM: "millimetres",
              DepthUnit.TUM: "TUM's value/5000"}


@dataclass(frozen=True, slots=True, kw_only=True)
class DepthUnitHint:
    """A depth image whose median is implausible for ``unit``, and the unit that fits."""

    unit: str
    """The unit the depth was read with (a ``DepthFileEncoding`` value)."""
    median_m: float
    """Median of the valid depth as read, in metres."""
    likely_unit: str = ""
    """A linear unit under which the median is plausible ("" when none is)."""
    likely_median_m: float = math.nan
    """The median read as ``likely_unit``."""

    def text(self) -> str:
        """One sentence: the median, why it is implausible and, if known, the likely unit."""
        low, high = PLAUSIBLE_MEDIAN_M
        out = (f"read as {self.unit} its median depth is {self.median_m:.3g} m, implausible for "
               f"an RGB-D camera ({low:g} to {high:g} m)")
        if self.likely_unit:
            out += (f"; read as {self.likely_unit} ({_UNIT_TEXT[DepthUnit(self.likely_unit)]}) "
                    f"it would be {self.likely_median_m:.3g} m")
        return out


def check_depth_unit(depth_m: NDArray[Any], *, unit: str) -> DepthUnitHint | None:
    """None when the valid (finite, > 0) depth of ``depth_m`` (metres, read as ``unit``) has a
    plausible median, or no valid pixel; else a hint, naming the likely unit when ``unit`` is
    linear (``m``, ``mm``, ``tum``) and another linear unit makes the median plausible."""
    d = np.asarray(depth_m, dtype=np.float64)
    valid = d[np.isfinite(d) & (d > 0)]
    if not valid.size:
        return None
    median = float(np.median(valid))
    low, high = PLAUSIBLE_MEDIAN_M
    if low <= median <= high:
        return None
    try:
        scale = DepthUnit(unit).scale
    except ValueError:  # nyu, sun: not a scale of another unit
        return DepthUnitHint(unit=unit, median_m=median)
    fits = [(u, median * u.scale / scale) for u in DepthUnit if u.value != unit]
    fits = [(u, m) for u, m in fits if low <= m <= high]
    if not fits:
        return DepthUnitHint(unit=unit, median_m=median)
    best, best_m = min(fits, key=lambda f: abs(math.log(f[1] / _GOOD_MEDIAN_M)))
    return DepthUnitHint(unit=unit, median_m=median, likely_unit=best.value,
                         likely_median_m=best_m)


def depth_unit_warning(depth_m: NDArray[Any], *, unit: str, command: str, where: str,
                       fix: Callable[[str], str]) -> str | None:
    """The one ``rgbd-detect COMMAND: warning:`` line for the CLI to print when ``depth_m`` is
    implausible for ``unit`` (None when it is plausible): ``where`` (the file or recording),
    the hint, and ``fix(likely unit)``, what to change (called with "" when no unit fits)."""
    hint = check_depth_unit(depth_m, unit=unit)
    if hint is None:
        return None
    program = f"rgbd-detect {command}" if command else "rgbd-detect"
    return f"{program}: warning: {where}: {hint.text()}: {fix(hint.likely_unit)}"
