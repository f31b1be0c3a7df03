"""Objects resting on objects: a component with a horizontal face above its foot (a cabinet's
top, a box's lid) and what stands on that face.

Supports (tables, the floor) are large; a globe on a cabinet, bottles on it, stand on a face
too small to be one, so 3D connectivity gives the cabinet and its load as one component.
For each standing component, the horizontal pixels (surface normal within the supports'
``horizontal_max_deg`` of 'up') at one level at least ``min_level_m`` above its own
support, covering ``min_face_m2`` (facing area) in ``min_face_px`` pixels or more,
are a *face*.  Without the face's pixels the component falls into parts:

- a *holder* hardly rises above the face (the cabinet under its top);
- a part that mostly rises above it, from right above it and touching it, *rests* on it (a
  bottle joined to the cabinet only through the top) and becomes a component of its own;
- a mixed part (a globe whose underside the camera cannot see, joined to the cabinet's front
  at its edge) is cut at the face's level when the face is at least
  ``cut_min_level_m`` up (furniture, not a lid): what rises above it, starting within
  ``cut_foot_m`` of it, rests on it.

A face holds nothing unless a holder and a resting part are both found, and a resting part
spans at most ``_MAX_WIDTH_SHARE`` of the columns of itself and the face (a chair's back, as
wide as its seat, is the chair's).  The face stays the holder's (its top) but where it meets
a resting part, a cut (so the watershed's markers part there); faces lower down are tried
without it, from the highest down.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from segmentation.core.errors import ValidationError

__all__ = ["RestingSettings", "Split", "split_resting"]

_LEVEL_BIN_M = 0.01  # faces are found on a histogram of heights with this bin (±1 bin smoothed)
_MAX_LEVEL_BINS = 400  # heights up to 4 m above a support are searched for faces
_BAND_M = 0.015  # a face's pixels lie within this (or the depth noise) of its level
_HOLDER_ABOVE = 0.1  # a part with at most this share of its pixels above the face holds it
_RESTING_ABOVE = 0.7  # a part with at least this share above the face rests on it
_FOOT_QUANTILE = 10  # percentile of a part's heights that is its foot
_MAX_WIDTH_SHARE = 0.8  # a resting part spans at most this share of its and the face's columns:
# a chair's back, as wide as its seat, is the chair's, a bottle on a cabinet is not
_K3 = np.ones((3, 3), np.uint8)


@dataclass(frozen=True, slots=True, kw_only=True)
class RestingSettings:
    """When a horizontal face of an object holds other objects (see the module docstring)."""

    min_level_m: float = 0.06
    """A face this high above the object's own support or higher may hold objects (0 = never);
    lower takes the top of a low object for a shelf (at 0.04 m a desk phone's handset left
    its cradle)."""
    min_face_m2: float = 0.0008
    """Facing-camera area of a face; smaller takes a few noisy normals on a rounded top for one."""
    min_face_px: int = 20
    """Depth-analysis pixels of a face, for the same trade-off at close range."""
    foot_m: float = 0.03
    """A resting part's foot lies within this above the face; more parts things behind it."""
    cut_min_level_m: float = 0.15
    """Faces this high (furniture tops) also cut mixed parts at their level; lower cuts low
    objects (a phone, a book) at the noise of their own tops."""
    cut_foot_m: float = 0.1
    """A part cut off starts within this above the face (the camera does not see the underside
    of a globe on a cabinet); more cuts off things standing behind the furniture."""

    def __post_init__(self) -> None:
        for name in ("min_level_m", "min_face_m2", "foot_m", "cut_min_level_m", "cut_foot_m"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | float) or not 0 <= v < 10:
                raise ValidationError(f"objects.resting.{name}", v, "a number 0 <= x < 10 (m, m²)")
        if isinstance(self.min_face_px, bool) or not isinstance(self.min_face_px, int) \
                or self.min_face_px < 1:
            raise ValidationError("objects.resting.min_face_px", self.min_face_px, "an integer >= 1")


@dataclass(frozen=True, slots=True)
class Split:
    """The components after the split: the grid labels, their number, the candidate pixels
    left (the face pixels beside a resting part leave them, a cut) as flat indices, labels and
    noise tolerance, and each component's own support level."""

    comp: NDArray[np.int32]
    n: int
    idx: NDArray[np.intp]
    c: NDArray[np.int32]
    tol: NDArray[np.float32]
    own_level: NDArray[np.float64]


def split_resting(comp: NDArray[np.int32], n: int, idx: NDArray[np.intp], c: NDArray[np.int32],
                  own_level: NDArray[np.float64], own_height: NDArray[np.float32],
                  horizontal: NDArray[np.bool_], pixel_area: NDArray[np.float32],
                  tol: NDArray[np.float32], min_px: int, contact_px: int,
                  s: RestingSettings) -> Split | None:
    """Components ``comp`` (grid, 1..n-1) with what rests on their faces split off; None when
    nothing rests anywhere.

    ``idx`` are the flat grid indices of the candidate pixels and ``c`` their components,
    ``own_height`` their heights above their component's own support (NaN: none), ``tol``
    their noise tolerance; ``horizontal`` (grid) marks horizontal pixels and ``pixel_area``
    (grid) each pixel's facing area.  Parts split off keep their holder's support level.
    """
    if s.min_level_m <= 0:
        return None
    standing = np.isfinite(own_level)
    hz = horizontal.ravel()[idx] & standing[c] & (own_height >= np.float32(s.min_level_m))
    if not hz.any():
        return None
    nb = _MAX_LEVEL_BINS
    b = np.clip((own_height[hz] / _LEVEL_BIN_M).astype(np.int64), 0, nb - 1)
    area = np.bincount(c[hz].astype(np.int64) * nb + b, weights=pixel_area.ravel()[idx[hz]],
                       minlength=n * nb).reshape(n, nb)
    area = area + np.roll(area, 1, axis=1) + np.roll(area, -1, axis=1)
    # a face is a level holding enough horizontal area, at a peak of the component's histogram
    faces = ((area >= s.min_face_m2) & (area >= np.roll(area, 1, axis=1))
             & (area > np.roll(area, -1, axis=1)))
    faces[0] = False
    labels, levels = c.copy(), list(own_level)
    comp_out = comp.copy()
    tried = np.zeros(len(c), bool)
    gone = np.zeros(len(c), bool)
    width = comp.shape[1]
    for k in np.flatnonzero(faces.any(axis=1)).tolist():
        for lb in np.flatnonzero(faces[k])[::-1].tolist():  # the highest face first
            sel = np.flatnonzero((labels == k) & ~tried)
            parts = _resting_parts(sel, idx, own_height, horizontal, tol, (lb + 0.5) * _LEVEL_BIN_M,
                                   width, min_px, contact_px, s)
            if parts is None:
                continue
            face, contact, resting = parts
            for part in resting:
                on = sel[part]
                labels[on] = len(levels)
                comp_out.ravel()[idx[on]] = len(levels)
                levels.append(float(own_level[k]))
            tried[sel[face]] = True  # the holder's top still, but lower faces are tried without it
            gone[sel[contact]] = True  # where they meet: a cut, so the markers part there
    if len(levels) == n:
        return None
    comp_out.ravel()[idx[gone]] = 0
    keep = ~gone
    return Split(comp_out, len(levels), idx[keep], labels[keep], tol[keep],
                 np.asarray(levels, np.float64))


def _resting_parts(sel: NDArray[np.intp], idx: NDArray[np.intp], own_height: NDArray[np.float32],
                   horizontal: NDArray[np.bool_], tol: NDArray[np.float32], level: float,
                   width: int, min_px: int, contact_px: int, s: RestingSettings,
                   ) -> tuple[NDArray[np.bool_], NDArray[np.bool_], list[NDArray[np.bool_]]] | None:
    """For one component's pixels ``sel`` and a face ``level``: the face's pixels, those of
    them beside a resting part and the resting parts (masks over ``sel``), or None when the
    face holds nothing."""
    h = own_height[sel]
    band = np.maximum(np.float32(_BAND_M), tol[sel])
    face = horizontal.ravel()[idx[sel]] & (np.abs(h - np.float32(level)) <= band)
    if int(face.sum()) < s.min_face_px:
        return None
    ys, xs = np.divmod(idx[sel], width)
    ys, xs = ys - ys.min(), xs - xs.min()
    shape = (int(ys.max()) + 1, int(xs.max()) + 1)

    def image(mask: NDArray[np.bool_]) -> NDArray[np.uint8]:
        out = np.zeros(shape, np.uint8)
        out[ys[mask], xs[mask]] = 1
        return out

    def near(mask: NDArray[np.bool_]) -> NDArray[np.bool_]:
        return np.asarray(cv2.dilate(image(mask), _K3)[ys, xs] > 0)

    m, part_im = cv2.connectedComponents(image(~face), connectivity=4)
    part = np.where(face, 0, part_im[ys, xs])
    above = h > np.float32(level) + band
    by_face = near(face)
    face_x = (int(xs[face].min()), int(xs[face].max()))

    def narrow(mask: NDArray[np.bool_]) -> bool:  # narrower than the face it stands on
        lo, hi = int(xs[mask].min()), int(xs[mask].max())
        return hi - lo + 1 <= _MAX_WIDTH_SHARE * (max(hi, face_x[1]) - min(lo, face_x[0]) + 1)
    holders, resting = 0, []
    for p in range(1, m):
        on = part == p
        if int(on.sum()) < min_px:
            continue
        share = float(above[on].mean())
        if share <= _HOLDER_ABOVE:
            holders += 1
        elif (share >= _RESTING_ABOVE
              and float(np.nanpercentile(h[on], _FOOT_QUANTILE)) <= level + s.foot_m
              and int(np.count_nonzero(on & by_face)) >= contact_px and narrow(on)):
            resting.append(on)
        elif level >= s.cut_min_level_m:  # mixed: cut at the face's level
            cut = [q for q in _cut_above(on, above, h, level, near(on & ~above) | by_face, shape,
                                         ys, xs, min_px, contact_px, s) if narrow(q)]
            if cut:
                resting.extend(cut)
                holders += 1
    if holders == 0 or not resting:
        return None
    contact = face & near(np.logical_or.reduce(resting))
    return face, contact, resting


def _cut_above(on: NDArray[np.bool_], above: NDArray[np.bool_], h: NDArray[np.float32],
               level: float, by_lower: NDArray[np.bool_], shape: tuple[int, int],
               ys: NDArray[np.intp], xs: NDArray[np.intp], min_px: int, contact_px: int,
               s: RestingSettings) -> list[NDArray[np.bool_]]:
    """The pieces of part ``on`` above the face that start right above it and touch the rest
    of the part or the face (masks over the component's pixels)."""
    upper = on & above
    im = np.zeros(shape, np.uint8)
    im[ys[upper], xs[upper]] = 1
    k, lab = cv2.connectedComponents(im, connectivity=4)
    pieces = np.where(upper, lab[ys, xs], 0)
    out = []
    for q in range(1, k):
        oq = pieces == q
        if (int(oq.sum()) >= min_px
                and float(np.nanpercentile(h[oq], _FOOT_QUANTILE)) <= level + s.cut_foot_m
                and int(np.count_nonzero(oq & by_lower)) >= contact_px):
            out.append(oq)
    return out
