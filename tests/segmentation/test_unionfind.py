"""The union-find helpers the region merges share."""

from __future__ import annotations

import numpy as np

from segmentation.unionfind import find, roots, union


def test_union_find_and_roots() -> None:
    parent = np.arange(6, dtype=np.int64)
    union(parent, 4, 5)
    union(parent, 5, 2)
    union(parent, 1, 0)
    assert find(parent, 5) == find(parent, 4) == 2
    assert find(parent, 1) == 0 and find(parent, 3) == 3
    np.testing.assert_array_equal(roots(parent), [0, 0, 2, 3, 2, 2])
    union(parent, 0, 4)
    np.testing.assert_array_equal(roots(parent), [0, 0, 0, 3, 0, 0])
