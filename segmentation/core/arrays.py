"""Array helpers shared by every package: read-only results that callers cannot change."""

from __future__ import annotations

from typing import Any

from numpy.typing import NDArray

__all__ = ["make_read_only", "read_only_view"]


def read_only_view(a: NDArray[Any]) -> NDArray[Any]:
    """A read-only view of ``a``; ``a`` itself stays writeable."""
    v = a.view()
    v.flags.writeable = False
    return v


def make_read_only(a: NDArray[Any]) -> NDArray[Any]:
    """``a`` itself, marked read-only (no view): for arrays nobody else holds."""
    a.flags.writeable = False
    return a
