"""Union-find over a parent array (label i's parent at ``parent[i]``), for merging regions."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

__all__ = ["find", "roots", "union"]


def find(parent: NDArray[np.int64] | list[int], i: int) -> int:
    """The root of ``i``, halving the path on the way (a list is faster in a Python loop)."""
    while parent[i] != i:
        parent[i] = parent[parent[i]]
        i = int(parent[i])
    return i


def union(parent: NDArray[np.int64], a: int, b: int) -> None:
    """Join the sets of ``a`` and ``b`` under the smaller root."""
    ra, rb = find(parent, a), find(parent, b)
    if ra != rb:
        parent[max(ra, rb)] = min(ra, rb)


def roots(parent: NDArray[np.int64]) -> NDArray[np.int64]:
    """The root of every element at once (pointer jumping, vectorised)."""
    out = parent.copy()
    while True:
        nxt = out[out]
        if np.array_equal(nxt, out):
            return out
        out = nxt
