"""Pieces to objects: the watershed's regions of one 3D component are merged unless the
evidence says two objects.

The distance-transform markers split a component at every neck, so a mug's rim, a drill's
handle or a chair's back come out as pieces of their own.  Two pieces of one component
(see :mod:`segmentation.objects3d`) stay apart only when each stands on its own (reaches
down to the component's bottom) and the boundary between them runs mostly along a depth
step or a concave crease, or their colors differ; otherwise a piece joins the neighbour it
shares the longest like-colored boundary with.  Pieces of one object group but of different
components (a chair's seat and its legs) are one object.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
from numpy.typing import NDArray

from segmentation.unionfind import find, roots

__all__ = ["merge_by_color", "merge_pieces"]

_COLOR_SCALE_LAB = 10.0  # a color difference this large (Lab) halves a boundary's pull
_PAIR_TABLE = 1 << 16  # label pairs are counted in a table of (n + 1)² codes up to this size
# (a few hundred kB, faster than sorting the codes); more labels sort them (np.unique)


def _pairs(lab: NDArray[np.int32], ev: NDArray[np.bool_]) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """Unique neighbour pairs (a < b) of labels 1 or 2 pixels apart (across a 1-px watershed
    line), with their counts and the counts at evidence pixels: returns (pairs (m, 2),
    counts (m, 2))."""
    codes = []
    evid = []
    n1 = int(lab.max()) + 1
    for d in (1, 2):
        for a, b, ea, eb in ((lab[:, :-d], lab[:, d:], ev[:, :-d], ev[:, d:]),
                             (lab[:-d, :], lab[d:, :], ev[:-d, :], ev[d:, :])):
            m = (a != b) & (np.minimum(a, b) > 0)
            am, bm = a[m], b[m]
            codes.append(np.minimum(am, bm).astype(np.int64) * n1 + np.maximum(am, bm))
            evid.append(ea[m] | eb[m])
    code = np.concatenate(codes)
    if len(code) == 0:
        return np.zeros((0, 2), np.int64), np.zeros((0, 2), np.int64)
    if n1 * n1 <= _PAIR_TABLE:  # one count per possible code, then the codes present
        cnt = np.bincount(code, minlength=n1 * n1)
        ecnt = np.bincount(code[np.concatenate(evid)], minlength=n1 * n1)
        uniq = np.flatnonzero(cnt)
        cnt, ecnt = cnt[uniq], ecnt[uniq]
    else:
        uniq, inv = np.unique(code, return_inverse=True)
        cnt = np.bincount(inv, minlength=len(uniq))
        ecnt = np.bincount(inv, weights=np.concatenate(evid).astype(np.float64), minlength=len(uniq))
    return (np.stack([uniq // n1, uniq % n1], axis=1),
            np.stack([cnt, ecnt.astype(np.int64)], axis=1))


def merge_pieces(labels: NDArray[np.int32], n: int, groups: NDArray[np.int32],
                 parts: NDArray[np.int32], own_height: NDArray[np.float32],
                 evidence: NDArray[np.bool_],
                 bgr: NDArray[np.uint8], *, foot_height_m: float, min_evidence: float,
                 min_color_lab: float) -> NDArray[np.int32]:
    """A lookup table over labels 0..n merging the pieces of each component (0 stays 0).

    ``labels`` are the regions 1..n on the depth-analysis grid, ``groups`` the object group
    of every grid pixel (0: none) and ``parts`` its 3D component: pieces of one group but of
    different components (a chair's seat and its legs) are one object; pieces of one
    component are two objects only on the evidence above.  ``own_height`` is the height
    above the pixel's own support, ``evidence`` the depth steps and creases, ``bgr`` the
    color on the same grid.  Pieces of no component (color cues) are never merged.
    """
    lut = np.arange(n + 1, dtype=np.int32)
    if n < 2:
        return lut
    in_comp = (labels > 0) & (groups > 0)
    grp_c = groups[in_comp]
    if len(grp_c) == 0:
        return lut
    # each piece's group: the group holding most of its component pixels
    lab_c = labels[in_comp]
    best = _majority(lab_c, grp_c, n)
    part = _majority(lab_c, parts[in_comp], n)
    g1 = int(grp_c.max()) + 1
    per_group = np.bincount(best[1:], minlength=g1)
    per_group[0] = 0
    if per_group.max(initial=0) < 2:
        return lut  # no component holds two pieces
    # only pieces of groups with two or more pieces can merge: work inside their box
    multi = per_group[best] >= 2
    multi[0] = False
    chosen = multi[labels]
    x, y, w, h = cv2.boundingRect(chosen.view(np.uint8))
    crop = (slice(y, y + h), slice(x, x + w))
    labels = np.where(chosen[crop], labels[crop], 0).astype(np.int32, copy=False)
    in_comp, own_height, evidence, bgr = in_comp[crop], own_height[crop], evidence[crop], bgr[crop]
    # a piece stands when it reaches down to its group's bottom (a ball touches the table
    # out of sight, so the bottom is where its group's depth ends, not the table itself)
    meas = in_comp & (labels > 0) & np.isfinite(own_height)
    bottom = np.full(n + 1, np.inf)
    np.minimum.at(bottom, labels[meas], own_height[meas].astype(np.float64))
    g_bottom = np.full(g1, np.inf)
    order = np.argsort(bottom, kind="stable")[::-1]  # the lowest written last
    g_bottom[best[order]] = bottom[order]
    foot_at = np.maximum(g_bottom, 0.0) + foot_height_m
    stands = bottom <= foot_at[best]
    stands0 = stands.copy()  # each piece's own, before merging
    size = np.bincount(labels.ravel(), minlength=n + 1).astype(np.int64)
    mean = _mean_lab(labels, bgr, n)
    pairs, counts = _pairs(labels, evidence)
    parent = np.arange(n + 1, dtype=np.int64)
    same = (best[pairs[:, 0]] > 0) & (best[pairs[:, 0]] == best[pairs[:, 1]])
    # long boundaries between like colors first, so a piece without a foot joins the
    # neighbour it belongs with (a mug's inside its mug, not the can in front of it)
    dist = np.linalg.norm(mean[pairs[:, 0]] - mean[pairs[:, 1]], axis=1)
    affinity = counts[:, 0] / (1.0 + dist / _COLOR_SCALE_LAB)
    candidates = np.flatnonzero(same)
    # the loop runs on Python lists: numpy scalars cost more than the work on them
    par = parent.tolist()
    col = mean.tolist()
    siz = size.tolist()
    st0 = stands0.tolist()
    stn = stands.tolist()
    pr, ct = pairs.tolist(), counts.tolist()
    for k in candidates[np.argsort(-affinity[candidates], kind="stable")].tolist():
        a, b = pr[k]
        ra, rb = find(par, a), find(par, b)
        total, ev = ct[k][0], ct[k][1]
        # two objects: each of the two pieces that meet here stands on its own (a chair's seat
        # does not, so its legs stay with it whatever their color), and a depth step runs
        # along most of the boundary or their colors differ
        if st0[a] and st0[b] and (ev >= min_evidence * total
                                  or math.dist(col[ra], col[rb]) >= min_color_lab):
            continue  # two objects: each stands, and depth or color separates them
        if ra != rb:
            keep = _absorb(par, col, siz, ra, rb)
            stn[keep] = stn[ra] or stn[rb]
    parent = np.asarray(par, np.int64)
    size = np.asarray(siz, np.int64)
    stands = np.asarray(stn, bool)
    # a piece without a foot and without a neighbour of its group (a chair's seat over its
    # legs, the depth of the post between them missing), or of another 3D component of the
    # group (a leg), joins the group's largest piece
    root = roots(parent)
    for g in np.flatnonzero(per_group >= 2).tolist():
        members = np.unique(root[np.flatnonzero(best == g)])
        if len(members) < 2:
            continue
        main = int(members[np.argmax(size[members] * (1 + stands[members]))])
        for r in members.tolist():
            if r != main and (not stands[r] or part[r] != part[main]):
                parent[r] = main
    _, dense = np.unique(roots(parent)[1:], return_inverse=True)
    lut[1:] = (dense + 1).astype(np.int32)
    return lut


def merge_by_color(labels: NDArray[np.int32], n: int, bgr: NDArray[np.uint8], *,
                   max_color_lab: float) -> NDArray[np.int32]:
    """A lookup table over labels 0..n merging neighbours whose mean colors lie within
    ``max_color_lab`` (Lab) of each other (a wall's pieces), the closest pairs first."""
    lut = np.arange(n + 1, dtype=np.int32)
    pairs, _ = _pairs(labels, np.zeros(labels.shape, bool))
    if len(pairs) == 0:
        return lut
    mean = _mean_lab(labels, bgr, n)
    dist = np.linalg.norm(mean[pairs[:, 0]] - mean[pairs[:, 1]], axis=1)
    par = list(range(n + 1))
    col = mean.tolist()
    siz = np.bincount(labels.ravel(), minlength=n + 1).tolist()
    pr = pairs.tolist()
    for k in np.argsort(dist, kind="stable").tolist():
        ra, rb = find(par, pr[k][0]), find(par, pr[k][1])
        if ra != rb and math.dist(col[ra], col[rb]) < max_color_lab:
            _absorb(par, col, siz, ra, rb)
    _, dense = np.unique(roots(np.asarray(par, np.int64))[1:], return_inverse=True)
    lut[1:] = (dense + 1).astype(np.int32)
    return lut


def _absorb(par: list[int], col: list[list[float]], siz: list[int], ra: int, rb: int) -> int:
    """Merge roots ``ra`` and ``rb`` of a union-find (in place): the larger keeps its label,
    the mean color becomes the size-weighted mean of both; returns the kept root."""
    keep, drop = (ra, rb) if siz[ra] >= siz[rb] else (rb, ra)
    par[drop] = keep
    both = max(siz[keep] + siz[drop], 1)
    col[keep] = [(u * siz[keep] + v * siz[drop]) / both
                 for u, v in zip(col[keep], col[drop], strict=True)]
    siz[keep] += siz[drop]
    return keep


def _majority(labels: NDArray[np.int32], values: NDArray[np.int32], n: int) -> NDArray[np.int64]:
    """The most frequent value under each label 1..n (0 where a label has none); ``values``
    are small dense numbers (a joint histogram)."""
    out = np.zeros(n + 1, np.int64)
    if len(labels) == 0:
        return out
    v1 = int(values.max()) + 1
    joint = np.bincount(labels.astype(np.int64) * v1 + values, minlength=(n + 1) * v1)
    joint = joint.reshape(n + 1, v1)
    out[:] = np.argmax(joint, axis=1)
    out[joint.max(axis=1) == 0] = 0
    return out


def _mean_lab(labels: NDArray[np.int32], bgr: NDArray[np.uint8], n: int) -> NDArray[np.float64]:
    """Mean color of each label 1..n in Lab (L 0-100): the BGR means, converted (label 0,
    nobody's, is not read: it gets black's)."""
    flat = labels.ravel()
    idx = np.flatnonzero(flat)  # the labelled pixels only: the crops are mostly background
    lab_of = flat[idx]
    size = np.maximum(np.bincount(lab_of, minlength=n + 1), 1)
    chans = np.ascontiguousarray(bgr.reshape(-1, 3)[idx].T, dtype=np.float64)  # 3 contiguous rows
    sums = np.stack([np.bincount(lab_of, weights=ch, minlength=n + 1) for ch in chans], axis=1)
    means = (sums / size[:, None]).astype(np.float32) / np.float32(255.0)
    lab = cv2.cvtColor(means.reshape(1, -1, 3), cv2.COLOR_BGR2Lab).reshape(-1, 3)  # one row: fast
    return np.asarray(lab, np.float64)
