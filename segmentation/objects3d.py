"""Objects from 3D connectivity: the organized cloud's components, each tied to its support.

The points off every support (and off the wall behind the table) are split into connected
components by the depth discontinuities (PCL's organized connected-component segmentation
on the depth-analysis grid).  A component is an object candidate when it stands on a support
(its foot touches the support in the image, within ``max_base_height_m`` of its level) and
rises above it; the highest such support is its own.  A component that meets an elevated
support only at the support's own height and never rises above it, or a narrow post under
its extent, is that support's structure (a table's legs, apron or front panel) and is
dropped.  A component that touches no support but hangs over one's extent (its convex hull
on the support's plane: a polygonal prism) belongs to it, grouped with the standing parts
it lies over (a chair's seat with its legs and base); components that stand on nothing and
hang over nothing while supports are in view (wall and door fragments) are dropped.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from enum import IntEnum

import cv2
import numpy as np
from numpy.typing import NDArray
from scipy import ndimage

from segmentation.core.errors import ValidationError
from segmentation.footprints import Footprints, inside_hull
from segmentation.regions import label_lut
from segmentation.resting import RestingSettings, split_resting
from segmentation.supports import Support
from segmentation.unionfind import roots, union

__all__ = ["ObjectsSettings", "SupportedObjects", "Verdict", "objects_on_supports"]

class Verdict(IntEnum):
    """What became of a candidate component."""

    NONE = 0  # not a candidate (a support, background, a depth step, no depth)
    OBJECT = 1  # an object on its support
    STRUCTURE = 2  # a support's legs or apron
    UNSUPPORTED = 3  # stands on no support and hangs over none (wall and door fragments)
    FLAT = 4  # does not rise above its support


@dataclass(frozen=True, slots=True, kw_only=True)
class ObjectsSettings:
    """How 3D components are tied to the supports they stand on or hang over."""

    contact_px: int = 3
    """Image distance (depth-analysis pixels) within which a component touches a support."""
    min_contact_px: int = 3
    """Pixels of a component that must touch its support; fewer ties noise to tables."""
    structure_tol_m: float = 0.04
    """A component touching an elevated support within this of its level, and not rising
    above it, is the support's structure (legs, apron)."""
    footprint_cell_m: float = 0.05
    """Cell of the footprints on the support plane: components whose footprints share a cell
    are one object (a chair's seat over its legs); larger groups objects standing close."""
    max_below_fraction: float = 0.05
    """A component with more than this share of its pixels below a support's level does not
    stand on it (a chair in front of a desk reaches below the desk top)."""
    post_max_width_m: float = 0.1
    """A component standing under an elevated support's extent, lower than its top and at
    most this wide, is one of its legs; wider keeps fewer objects stored under tables."""
    under_fraction: float = 0.5
    """A standing component with at least this share of its footprint under a hanging one is
    part of it (the legs under a chair's seat); lower joins objects that stand beside each
    other under a shared overhang."""
    over_fraction: float = 0.5
    """A hanging component with at least this share of its footprint over a larger hanging
    one is part of it (a chair's back over its seat); lower joins things that hang side by
    side."""
    base_max_height_m: float = 0.2
    """A standing piece no higher than this above its support, alone in its group (a chair's
    star base seen as its arms), may join a hanging component above it (the seat): higher
    ties more low things to what hangs over them."""
    base_reach_m: float = 0.4
    """...when that component's footprint centre lies within this of the piece's (about a
    chair base's radius): larger ties bases to seats farther off; 0 ties none."""
    min_rise_fraction: float = 0.1
    """Share of a component's pixels that must stand higher than ``min_height_m`` above its
    support; lower keeps flat patches of noise, higher loses low objects."""
    resting: RestingSettings = field(default_factory=RestingSettings)
    """When a horizontal face of an object (a cabinet's top, a lid) holds other objects."""

    def __post_init__(self) -> None:
        for name in ("contact_px", "min_contact_px"):
            if getattr(self, name) < 1:
                raise ValidationError(f"objects.{name}", getattr(self, name), "an integer >= 1")
        for name in ("structure_tol_m", "footprint_cell_m", "post_max_width_m"):
            if getattr(self, name) <= 0:
                raise ValidationError(f"objects.{name}", getattr(self, name), "a length > 0 (m)")
        for name in ("base_max_height_m", "base_reach_m"):
            if not getattr(self, name) >= 0:
                raise ValidationError(f"objects.{name}", getattr(self, name),
                                      "a length >= 0 (m; 0 = chair bases are not tied)")
        for name in ("max_below_fraction", "under_fraction", "over_fraction", "min_rise_fraction"):
            if not 0 <= getattr(self, name) <= 1:
                raise ValidationError(f"objects.{name}", getattr(self, name), "0 <= f <= 1")


@dataclass(frozen=True, slots=True, eq=False)
class SupportedObjects:
    """The object foreground and, per grid pixel, the height above its own support (NaN where
    no support is known), the object group of each pixel (0: none) and what was decided
    about each candidate component (a :class:`Verdict` per pixel, for pictures)."""

    foreground: NDArray[np.bool_]
    own_height: NDArray[np.float32]
    components: NDArray[np.int32]
    verdict: NDArray[np.uint8]
    parts: NDArray[np.int32]
    """The 3D component of every object pixel (0: none); ``components`` groups them."""


def objects_on_supports(points: Callable[[], NDArray[np.float32]], up: NDArray[np.float64],
                        height: NDArray[np.float32], valid: NDArray[np.bool_],
                        edges: NDArray[np.bool_], background: NDArray[np.bool_],
                        supports: list[Support], tol: NDArray[np.float32], *,
                        settings: ObjectsSettings, min_height_m: float, max_height_m: float,
                        max_base_height_m: float, min_component_px: int,
                        horizontal: NDArray[np.bool_] | None = None,
                        pixel_area: NDArray[np.float32] | None = None) -> SupportedObjects:
    """Components of ``valid`` grid pixels off the supports and ``background``, cut at
    ``edges``, kept when they stand on a support (see the module docstring): rising more
    than ``min_height_m`` above it (points higher than ``max_height_m`` are background),
    touching it within ``max_base_height_m`` of its level, of ``min_component_px`` or more.

    ``points()`` gives the organized cloud (h, w, 3) when footprints are needed (it is made
    only then); ``up`` is gravity's unit 'up' in the camera frame;
    ``height`` is the height above the dominant plane; supports' levels are on that scale.
    ``components`` of the result numbers the objects' groups: components whose footprints
    overlap share a number.
    """
    s = settings
    on_support = np.zeros(height.shape, bool)
    for sup in supports:
        on_support |= sup.mask
    lowest = min(sup.level for sup in supports)
    with np.errstate(invalid="ignore"):
        candidate = (valid & ~on_support & ~background & ~edges
                     & (height > np.float32(lowest + min_height_m) + tol))
    n, comp_any = cv2.connectedComponents(candidate.view(np.uint8), connectivity=4)
    comp = np.asarray(comp_any, np.int32)
    idx = np.flatnonzero(candidate)  # the work below runs on candidate pixels only
    c = comp.ravel()[idx]
    tc = tol.ravel()[idx]
    total = np.maximum(np.bincount(c, minlength=n), 1)
    tiny = total < min_component_px  # specks: neither objects nor parts worth tying

    def count(m: NDArray[np.bool_]) -> NDArray[np.int64]:
        return np.bincount(c[m], minlength=n)

    own_level = np.full(n, np.nan)
    structure = np.zeros(n, bool)
    k = 2 * s.contact_px + 1
    ring = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k))
    rise_of = {id(sup): sup.heights(height) for sup in supports}  # each support's, once
    for sup in sorted(supports, key=lambda x: x.level):  # higher supports win
        near = (cv2.dilate(sup.mask.view(np.uint8), ring).ravel()[idx] > 0)
        rel = rise_of[id(sup)].ravel()[idx]
        below = rel < -np.float32(s.structure_tol_m)
        foot = near & ~below & (rel < np.float32(max_base_height_m))
        # it stands on this support when it touches it and does not reach below it
        stands = (count(foot) >= s.min_contact_px) & (count(below) <= s.max_below_fraction * total)
        own_level[stands] = sup.level
        if sup.level > lowest:  # an elevated support: its legs and apron meet it at its level
            touch = near & (np.abs(rel) < np.float32(s.structure_tol_m))
            rises = rel > np.float32(min_height_m) + tc
            structure |= (count(touch) >= s.min_contact_px) & (count(rises) < s.min_contact_px)
    if horizontal is not None and pixel_area is not None:  # what rests on a cabinet, a lid
        split = split_resting(comp, n, idx, c, own_level,
                              _own_heights(c, idx, own_level, rise_of, supports), horizontal, pixel_area, tc,
                              min_component_px, s.min_contact_px, s.resting)
        if split is not None:
            comp, n, idx, c, tc, own_level = (split.comp, split.n, split.idx, split.c, split.tol,
                                              split.own_level)
            structure = np.concatenate([structure, np.zeros(n - len(structure), bool)])
            total = np.maximum(np.bincount(c, minlength=n), 1)
            tiny = total < min_component_px
    fp: Footprints | None = None  # made when first needed
    if len(supports) > 1:  # a table's legs and its other posts, under its top
        fp = Footprints(points(), height, comp, n, supports, up)
        structure |= _posts(fp, own_level, supports, s)
    floating = np.isnan(own_level) & ~structure & ~tiny
    floating[0] = False
    group = np.arange(n)
    if floating.any():  # above a support's extent (a prism), not touching it: a chair's seat
        fp = fp or Footprints(points(), height, comp, n, supports, up)
        _tie_floating(fp, floating, own_level, group, supports, s)
    own = _own_heights(c, idx, own_level, rise_of, supports)
    with np.errstate(invalid="ignore"):
        low_enough = own < np.float32(max_height_m)
        rise = (own > np.float32(min_height_m) + tc) & low_enough
    keep = (np.isfinite(own_level) & ~structure & ~tiny
            & (count(rise) >= s.min_rise_fraction * total))
    keep[0] = False
    kc = keep[c]
    fg = np.zeros(height.shape, bool)
    fg.ravel()[idx[kc & low_enough]] = True
    own_height = np.full(height.shape, np.nan, np.float32)
    own_height.ravel()[idx[kc]] = own[kc]
    for sup in supports:  # support pixels: their height above their own surface (about 0)
        own_height[sup.mask] = rise_of[id(sup)][sup.mask]
    # kept components and their groups numbered densely 1..k (small tables downstream)
    dense_part = label_lut(n, keep)
    dense_group = np.zeros(n, np.int32)
    roots = np.unique(group[keep])
    dense_group[keep] = np.searchsorted(roots, group[keep]).astype(np.int32) + 1
    groups = np.zeros(height.shape, np.int32)
    groups.ravel()[idx[kc]] = dense_group[c[kc]]
    parts = np.zeros(height.shape, np.int32)
    parts.ravel()[idx[kc]] = dense_part[c[kc]]
    verdict_of = np.select([keep, structure, np.isnan(own_level)],
                           [Verdict.OBJECT, Verdict.STRUCTURE, Verdict.UNSUPPORTED],
                           Verdict.FLAT).astype(np.uint8)
    verdict = np.zeros(height.shape, np.uint8)
    verdict.ravel()[idx] = verdict_of[c]
    return SupportedObjects(fg, own_height, groups, verdict, parts)


def _own_heights(c: NDArray[np.int32], idx: NDArray[np.intp], own_level: NDArray[np.float64],
                 rise_of: dict[int, NDArray[np.float32]], supports: list[Support]) -> NDArray[np.float32]:
    """Each candidate pixel's height above its component's own support (NaN: none)."""
    own = np.full(len(c), np.nan, np.float32)
    for sup in supports:
        on = own_level[c] == sup.level
        own[on] = rise_of[id(sup)].ravel()[idx[on]]
    return own


def _posts(fp: Footprints, own_level: NDArray[np.float64], supports: list[Support],
           s: ObjectsSettings) -> NDArray[np.bool_]:
    """Components under an elevated support's extent (standing on a lower support, or on
    none: a leg whose foot is hidden), narrower than ``post_max_width_m`` and lower than its
    top: its legs (a table's back legs, seen below its top, do not touch it in the image)."""
    out = np.zeros(fp.n, bool)
    elevated = [sup for sup in supports if sup.level > fp.lowest]
    top_level = max(x.level for x in elevated)
    cand = np.flatnonzero(np.isnan(own_level) | (own_level < top_level))
    cand = cand[cand > 0]
    if len(cand) == 0:
        return out
    c = fp.comp
    lo_a, hi_a = (np.asarray(f(fp.ab[:, 0], c, cand)) for f in (ndimage.minimum, ndimage.maximum))
    lo_b, hi_b = (np.asarray(f(fp.ab[:, 1], c, cand)) for f in (ndimage.minimum, ndimage.maximum))
    width = np.nan_to_num(np.maximum(hi_a - lo_a, hi_b - lo_b), nan=np.inf)
    top = np.nan_to_num(np.asarray(ndimage.maximum(fp.height, c, cand)), nan=np.inf)
    ca, cb, _ = fp.centroids(np.ones(len(c), bool))
    for sup in elevated:
        under = np.isnan(own_level[cand]) | (own_level[cand] < sup.level)
        ok = cand[under & (width <= s.post_max_width_m) & (top < sup.level + s.structure_tol_m)]
        out[inside_hull(fp.hull(sup), ca, cb, ok, margin=s.post_max_width_m)] = True  # legs at its edge
    return out


def _tie_floating(fp: Footprints, floating: NDArray[np.bool_], own_level: NDArray[np.float64],
                  group: NDArray[np.int64], supports: list[Support], s: ObjectsSettings) -> None:
    """Give floating components the support whose extent they hang over (in place), and
    group each with the standing components whose footprint overlaps its own.

    Footprints are cells of ``footprint_cell_m`` on the plane perpendicular to 'up'.
    """
    was_floating = floating.copy()
    n = fp.n
    obj_comp = fp.comp
    for sup in sorted(supports, key=lambda x: -x.level):  # the highest support first
        sel = floating[obj_comp]
        if not sel.any():
            break
        ca, cb, cnt = fp.centroids(sel)
        # ...and above it: a chair pushed under a desk hangs over the floor, not the desk
        low = sel & (fp.height < np.float32(sup.level - s.structure_tol_m))
        below = np.bincount(obj_comp[low], minlength=n)
        over = np.flatnonzero(floating & (below <= s.max_below_fraction * np.maximum(cnt, 1)))
        inside = inside_hull(fp.hull(sup), ca, cb, over)
        own_level[inside] = sup.level
        floating[inside] = False
    # tie each formerly floating component, on the same support, to the standing components
    # that lie mostly under it (a seat to its chair's legs or base), and to a larger hanging
    # component it lies mostly over (a chair's back to its seat).  Standing components that
    # merely touch its footprint (a chair under a wall of monitors) are not joined to it.
    hanging = was_floating & np.isfinite(own_level)
    if not hanging.any():
        return
    sel = np.isfinite(own_level)[obj_comp]
    ij = np.floor(fp.ab[sel] / np.float32(s.footprint_cell_m)).astype(np.int64) + 1
    ij -= ij.min(axis=0) - 1
    comp_sel = obj_comp[sel]
    width = int(ij[:, 1].max()) + 2
    key = ij[:, 0] * width + ij[:, 1]
    cells = np.unique(key * n + comp_sel)  # one code per (cell, component)
    n_cells: NDArray[np.int64] = np.bincount(cells % n, minlength=n)
    cell_of, member = np.divmod(cells, n)
    starts = np.flatnonzero(np.diff(np.concatenate([[-1], cell_of])) != 0)
    sizes = np.diff(np.append(starts, len(cells)))
    shared: dict[tuple[int, int], int] = {}
    hang, level = hanging.tolist(), own_level.tolist()  # Python lists: cheaper per item
    multi = sizes > 1  # cells holding two or more components
    for st, end in zip(starts[multi].tolist(), (starts + sizes)[multi].tolist(), strict=True):
        comps = member[st:end].tolist()
        for h in comps:
            if hang[h]:
                for o in comps:
                    if o != h and level[o] == level[h]:
                        shared[(h, o)] = shared.get((h, o), 0) + 1
    size = np.bincount(obj_comp, minlength=n)
    best: dict[int, tuple[int, int]] = {}  # hanging -> (shared cells, larger hanging parent)
    ca, cb, _ = fp.centroids(hanging[obj_comp])
    order = np.argsort(obj_comp, kind="stable")  # each component's pixels, as one slice
    starts = np.searchsorted(obj_comp[order], np.arange(n + 1))
    posts: dict[int, list[tuple[int, int]]] = {}  # standing -> [(hanging, shared cells)]
    for (hk, ok), n_shared in shared.items():
        if not hanging[ok]:
            posts.setdefault(ok, []).append((hk, n_shared))
        elif size[ok] > size[hk] and n_shared >= s.over_fraction * int(n_cells[hk]):
            rank = (n_shared, int(ok))  # a part over a larger hanging part: a chair's back
            if hk not in best or rank > best[hk]:
                best[hk] = rank
    for ok, hung in posts.items():
        pts = fp.ab[order[starts[ok]:starts[ok + 1]]].astype(np.float32)
        hull = np.asarray(cv2.convexHull(pts), np.float32)
        hks = np.array([hk for hk, _ in hung], np.int64)
        above_base = set(inside_hull(hull, ca, cb, hks).tolist())
        for hk, n_shared in hung:  # over its posts or base: a chair's seat, legs, star base
            if hk in above_base or n_shared >= s.under_fraction * int(n_cells[ok]):
                union(group, hk, ok)
    for child, (_, parent) in best.items():
        union(group, child, parent)
    _tie_bases(fp, hanging, own_level, group, s)
    group[:] = roots(group)


def _tie_bases(fp: Footprints, hanging: NDArray[np.bool_], own_level: NDArray[np.float64],
               group: NDArray[np.int64], s: ObjectsSettings) -> None:
    """A low piece on the floor (the lowest support) left alone (the visible arms of a
    chair's star base, whose column has no depth) joins the nearest hanging component above
    it on the floor that is larger than it, when that one's footprint centre lies within
    ``base_reach_m`` of the piece's (in place)."""
    n = fp.n
    c = fp.comp
    cnt = np.bincount(c, minlength=n)
    if not hanging.any() or cnt.max(initial=0) == 0:
        return
    height = fp.height.astype(np.float64)  # the tables' own type: ufunc.at's fast path
    top = np.full(n, -np.inf)
    np.maximum.at(top, c, np.nan_to_num(height, nan=-np.inf))
    low = np.full(n, np.inf)
    np.minimum.at(low, c, np.nan_to_num(height, nan=np.inf))
    ca, cb, _ = fp.centroids(np.ones(len(c), bool))
    alone = np.bincount(roots(group.copy()), minlength=n) == 1
    floor = own_level == fp.lowest
    bases = np.flatnonzero(floor & alone & (cnt > 0) & (top - fp.lowest < s.base_max_height_m))
    tops = np.flatnonzero(hanging & floor & (cnt > 0))
    for b in bases.tolist():
        cand = tops[(low[tops] > top[b]) & (cnt[tops] > cnt[b])]
        if len(cand) == 0:
            continue
        d = np.hypot(ca[cand] - ca[b], cb[cand] - cb[b])
        j = int(np.argmin(d))
        if d[j] <= s.base_reach_m:
            union(group, int(cand[j]), b)

