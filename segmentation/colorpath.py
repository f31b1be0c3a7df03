"""The color path: items of a flat scene found from color alone (no depth relief).

Used where depth says nothing (no valid depth, a constant depth, coins or cards on a table).
All sizes are fractions of the image size ``sqrt(H * W)`` (areas: of ``H * W``), so one set of
settings serves 384x303 and 1920x1080 alike.

1. A light Gaussian blur; the color in Lab.
2. The background (table) model: the background is the class that holds the border of the
   image (or of ``within``).  On a coarse grid, a masked Gaussian mean of the pixels believed
   background is refined from the border inwards: each pass keeps the pixels within
   ``contrast`` robust deviations (measured on the border ring) of the current model and
   narrows the Gaussian, so the model follows uneven lighting and texture-free vignetting
   but never an item (it is always interpolated from the table around it).
3. Foreground = pixels whose Lab distance from the model is larger than that threshold: items
   darker or lighter than the table, and items of the table's gray in another hue.  Holes are
   filled (a coin's relief, a card's print); an opening scaled to the image removes specks.
4. Markers = cores of local distance-transform peaks (a core per item, so touching coins part
   at their neck); sure background = the complement of the dilated foreground.
5. ``cv2.watershed`` on the (blurred) color image decides the band between them; regions are
   filtered by area (fractions of the image and of ``within``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from segmentation.errors import ValidationError, describe
from segmentation.regions import label_counts, label_lut

__all__ = ["ColorPathSettings", "color_regions"]

_GRID = 48  # long side (cells) of the background model's grid
_START_SCALE = 0.3  # Gaussian of the first background pass (fraction of the grid's long side)
_PRIOR = 1e-4  # weight of the previous pass's model in the next (where no background is near)
_MAD_TO_SIGMA = 1.4826  # median absolute deviation to standard deviation (normal data)
_STACK_PER_SIGMA = 4.8  # stack-blur kernel side per Gaussian sigma
_EDGE_WINDOW = 4.0  # the local item contrast is read this many blur sigmas (+3 px) around
_K3 = np.ones((3, 3), np.uint8)
_K5 = np.ones((5, 5), np.uint8)
_ONES3 = np.ones((1, 3), np.float32)


def _dist2(a: NDArray[np.float32], b: NDArray[np.float32]) -> NDArray[np.float32]:
    """Squared Euclidean distance (H, W) between two (H, W, 3) float32 images."""
    return np.asarray(cv2.transform(cv2.pow(cv2.subtract(a, b), 2), _ONES3), np.float32)


@dataclass(frozen=True, slots=True, kw_only=True)
class ColorPathSettings:
    """Settings of the color path (defaults suit items of 1/40 to 1/3 of the image across)."""

    blur_fraction: float = 0.005
    """Gaussian sigma of the pre-blur (fraction of image size); more smooths table texture and
    blurs the gap between items that nearly touch."""
    background_scale: float = 0.015
    """Final Gaussian of the background model (fraction of the grid); smaller follows uneven
    lighting more closely and swallows large faint items, larger leaves vignetting as items."""
    background_passes: int = 6
    """Refinement passes of the background model; more converges on stronger lighting
    gradients, each costs ~0.3 ms."""
    contrast: float = 3.0
    """Items differ from the background model by this many robust deviations of the border
    (plus ``contrast_floor``); lower finds faint items and more texture."""
    contrast_floor: float = 4.0
    """Lab units added to the threshold so a uniform table is not oversensitive to noise."""
    edge_fraction: float = 0.5
    """A foreground pixel must also differ from the table by this fraction of the strongest
    difference near it, so a strong item's edge lies halfway up its step and not in the blurred
    tail; higher gives thinner necks between touching items and holes in items, 0 disables."""
    mixed_spread: float = 2.0
    """Grid cells whose inner color spread exceeds this multiple of the border's typical one
    straddle an edge and never join the background model; lower keeps faint items out of it
    better, and follows textured or unevenly lit tables less."""
    """Lab units added to the threshold so a uniform table is not oversensitive to noise."""
    closing_fraction: float = 0.01
    """Closing diameter before holes are filled (fraction of image size); larger bridges wider
    gaps in an item's outline and joins more items that nearly touch (the cores still part them)."""
    opening_fraction: float = 0.01
    """Opening diameter (fraction of image size); larger removes more specks and thin parts."""
    core_fraction: float = 0.6
    """Markers are the parts of a blob deeper than this fraction of its local peak distance to
    the edge; higher splits touching items more eagerly and over-splits irregular ones."""
    strong_core_fraction: float = 0.5
    """A core's peak must reach this fraction of the largest distance around it, or it is a dent
    (a notch of a blob) and flooded from its neighbours; lower splits more, higher merges a
    small item into a big one it touches."""
    marker_growth: float = 0.5
    """Markers grow inside the foreground by this multiple of their core's peak distance (each
    pixel to its nearest core); more fixes the split between same-colored touching items by
    distance rather than by the watershed, and risks overriding a color boundary; 0 disables."""
    core_window_fraction: float = 0.15
    """Side of the local-peak window (fraction of image size), about an item's size; larger
    merges small items into big neighbours, smaller over-splits big ones."""
    band_fraction: float = 0.015
    """Width of the band around the foreground that the watershed decides (fraction of image
    size); wider recovers faint item edges and leaks more into the table."""
    edge_contrast: float = 0.7
    """A region's pixels must differ from the table just around it by this fraction of their
    difference from the background model (~1 for items); lower keeps soft-edged patches of
    shading and shadow, higher drops items whose surroundings are mis-segmented; 0 disables."""
    min_area_fraction: float = 1e-3
    """Regions smaller than this fraction of the image are dropped (noise vs small items)."""
    max_area_fraction: float = 0.25
    """Regions larger than this fraction of the image (or of ``within``) are background."""
    work_size: int = 320
    """The analysis (background, foreground, markers) runs downscaled to ``sqrt(H * W)`` of at
    most this many pixels, the watershed at full resolution; smaller is faster and misses small
    items."""

    def __post_init__(self) -> None:
        for name, ok, accepted in (
                ("blur_fraction", 0 <= self.blur_fraction <= 0.05, "0 <= f <= 0.05 (0: no blur)"),
                ("background_scale", 0 < self.background_scale <= _START_SCALE,
                 f"0 < f <= {_START_SCALE}"),
                ("background_passes", isinstance(self.background_passes, int)
                 and 1 <= self.background_passes <= 20, "an integer 1..20"),
                ("contrast", self.contrast > 0, "a number of deviations > 0"),
                ("contrast_floor", self.contrast_floor >= 0, "Lab units >= 0"),
                ("mixed_spread", self.mixed_spread >= 1, "a ratio >= 1"),
                ("edge_fraction", 0 <= self.edge_fraction < 1, "0 <= f < 1 (0: off)"),
                ("closing_fraction", 0 <= self.closing_fraction <= 0.1, "0 <= f <= 0.1 (0: none)"),
                ("opening_fraction", 0 <= self.opening_fraction <= 0.1, "0 <= f <= 0.1 (0: none)"),
                ("core_fraction", 0 < self.core_fraction < 1, "0 < f < 1"),
                ("strong_core_fraction", 0 <= self.strong_core_fraction <= 1, "0 <= f <= 1"),
                ("marker_growth", 0 <= self.marker_growth <= 2, "0 <= f <= 2 (0: off)"),
                ("core_window_fraction", 0 < self.core_window_fraction <= 1, "0 < f <= 1"),
                ("band_fraction", 0 < self.band_fraction <= 0.2, "0 < f <= 0.2"),
                ("edge_contrast", 0 <= self.edge_contrast < 1, "0 <= f < 1 (0: off)"),
                ("min_area_fraction", 0 <= self.min_area_fraction < 1, "0 <= f < 1"),
                ("max_area_fraction", self.min_area_fraction < self.max_area_fraction <= 1,
                 "min_area_fraction < f <= 1"),
                ("work_size", isinstance(self.work_size, int) and self.work_size >= 64,
                 "an integer >= 64")):
            if not ok:
                raise ValidationError(name, getattr(self, name), accepted)


def _check(bgr: Any, within: Any) -> tuple[NDArray[np.uint8], NDArray[np.bool_] | None]:
    if not (isinstance(bgr, np.ndarray) and bgr.dtype == np.uint8 and bgr.ndim == 3
            and bgr.shape[2] == 3 and bgr.shape[0] > 0 and bgr.shape[1] > 0):
        raise ValidationError("bgr", describe(bgr), "an (H, W, 3) uint8 BGR image")
    if within is None:
        return np.ascontiguousarray(bgr), None
    if not (isinstance(within, np.ndarray) and within.dtype == np.bool_
            and within.shape == bgr.shape[:2]):
        raise ValidationError("within", describe(within), f"a bool mask of shape {bgr.shape[:2]}")
    return np.ascontiguousarray(bgr), np.ascontiguousarray(within)


def _odd(size: float) -> int:
    return max(1, round(size) | 1)


def _foreground(lab: NDArray[np.float32], inside: NDArray[np.uint8], sigma: float,
                s: ColorPathSettings) -> tuple[NDArray[np.uint8], NDArray[np.float32]] | None:
    """Pixels (H, W) of ``lab`` (H, W, 3) whose color is not the background model's, inside
    ``inside`` (H, W), and the model (H, W, 3); None when ``inside`` has no border ring to
    start the model from."""
    h, w = inside.shape
    f = min(1.0, _GRID / max(h, w))
    size = (max(1, round(w * f)), max(1, round(h * f)))
    if inside.all():
        small = np.asarray(cv2.resize(lab, size, interpolation=cv2.INTER_AREA), np.float32)
        squares = np.asarray(cv2.resize(lab * lab, size, interpolation=cv2.INTER_AREA), np.float32)
        win = np.ones(small.shape[:2], bool)
    else:  # cell means of the pixels inside only (an area downscale, masked)
        inw = inside.astype(np.float32)[..., None]
        weighted = lab * inw
        sums = np.asarray(cv2.resize(np.concatenate([weighted, inw], axis=2), size,
                                     interpolation=cv2.INTER_AREA), np.float32)
        share = np.maximum(sums[..., 3:], 1e-3)
        win = sums[..., 3] > 0.5
        small = sums[..., :3] / share
        squares = np.asarray(cv2.resize(weighted * lab, size, interpolation=cv2.INTER_AREA),
                             np.float32) / share
    spread2 = np.sum(squares - small * small, axis=2)
    ring = win & (cv2.erode(win.view(np.uint8), _K3, borderType=cv2.BORDER_CONSTANT,
                            borderValue=0) == 0)
    if not ring.any():
        return None
    # cells straddling an item's edge have a large spread: never let them into the model, or
    # it would creep into a faint item from its edge inwards
    plain = win & (spread2 <= (s.mixed_spread ** 2) * float(np.median(spread2[ring])) + 1.0)
    gh, gw = small.shape[:2]
    yy, xx = np.mgrid[-1:1:gh * 1j, -1:1:gw * 1j]
    terms = np.stack([np.ones_like(xx), xx, yy, xx * xx, xx * yy, yy * yy], axis=2).reshape(-1, 6)
    flat = small.reshape(-1, 3)
    mask = ring
    model = np.zeros_like(small)
    stack = np.empty(small.shape[:2] + (4,), np.float32)
    for scale in np.geomspace(_START_SCALE, s.background_scale, s.background_passes):
        # the lighting as a quadratic surface (least squares over the background cells) plus a
        # masked Gaussian mean of what it leaves: a ramp or a vignette is followed right up to
        # the border, where a plain local mean would be biased towards the inside
        weighted = terms * mask.reshape(-1, 1)
        normal = weighted.T @ terms + np.eye(6) * 1e-3  # the weighted normal equations
        trend = (terms @ np.linalg.solve(normal, weighted.T @ flat)).reshape(small.shape).astype(np.float32)
        stack[..., 3] = mask
        stack[..., :3] = (small - trend) * stack[..., 3:]
        k = _odd(_STACK_PER_SIGMA * float(scale) * max(size))
        blurred = np.asarray(cv2.stackBlur(stack, (k, k)), np.float32)
        # far from every background cell (weight ~0) the coarser pass's residual stays
        model = trend + (blurred[..., :3] + _PRIOR * (model - trend)) / (blurred[..., 3:] + _PRIOR)
        dist2 = _dist2(small, model)
        # the spread of the background's own cells, capped by the border ring's (which is
        # background by definition) so items let in by a coarse pass cannot inflate it
        spread = np.sqrt(min(float(np.median(dist2[ring])), float(np.median(dist2[mask]))))
        mask = (dist2 < (s.contrast * _MAD_TO_SIGMA * spread + s.contrast_floor) ** 2) & plain
    up = np.asarray(cv2.resize(model, (w, h), interpolation=cv2.INTER_LINEAR), np.float32)
    dist2 = _dist2(lab, up)
    # the per-pixel threshold: the spread of the pixels of the background cells
    bg = cv2.resize(mask.view(np.uint8), (w, h), interpolation=cv2.INTER_NEAREST) > 0
    sample = dist2[::2, ::2][bg[::2, ::2]]
    spread = float(np.sqrt(np.median(sample))) if sample.size else 0.0
    thr = s.contrast * _MAD_TO_SIGMA * spread + s.contrast_floor
    fg = (dist2 > np.float32(thr * thr)) & (inside > 0)
    if s.edge_fraction > 0:
        # an edge lies where the color is halfway between the table's and the item's, not in
        # the blurred tail of a strong item (which would fatten the necks between items)
        k = _odd(_EDGE_WINDOW * sigma + 3)
        near = np.asarray(cv2.dilate(dist2, np.ones((k, k), np.uint8)), np.float32)
        fg &= dist2 >= np.float32(s.edge_fraction ** 2) * near
    return fg.view(np.uint8), up


def _fill_holes(fg: NDArray[np.uint8]) -> NDArray[np.uint8]:
    """``fg`` with every hole the image border cannot reach filled (a flood fill)."""
    h, w = fg.shape
    canvas = np.zeros((h + 2, w + 2), np.uint8)
    canvas[1:-1, 1:-1] = fg
    cv2.floodFill(canvas, np.zeros((h + 4, w + 4), np.uint8), (0, 0), 2)
    return np.asarray(canvas[1:-1, 1:-1] != 2, np.uint8)


def _morph(mask: NDArray[np.uint8], op: int, diameter: float) -> NDArray[np.uint8]:
    """``mask`` opened or closed with a disc of ``diameter`` pixels (unchanged below 2 px)."""
    k = _odd(diameter)
    if k <= 1:
        return mask
    disc = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k))
    return np.asarray(cv2.morphologyEx(mask, op, disc), np.uint8)


def _markers(fg: NDArray[np.uint8], window: int, s: ColorPathSettings) -> tuple[NDArray[np.int32], int]:
    """Markers 1..k: cores of local distance-transform peaks of the foreground.

    A pixel is core when its distance to the blob edge reaches ``core_fraction`` of the largest
    distance within the window (capped at its own blob's peak, so a small item beside a big one
    keeps its core): two touching items part where their neck is thinner than that.
    """
    nb, blobs = cv2.connectedComponents(fg, connectivity=8)
    dist = np.asarray(cv2.distanceTransform(fg, cv2.DIST_L2, 5), np.float32)
    local = np.asarray(cv2.dilate(dist, np.ones((window, window), np.uint8)), np.float32)
    on = fg > 0
    peak = np.zeros(nb, np.float32)
    np.maximum.at(peak, blobs[on], dist[on])
    ref = np.minimum(local, np.take(peak, blobs))
    core = ((dist >= np.float32(s.core_fraction) * ref) & (dist >= 1.0)).astype(np.uint8)
    # an opening cuts the 1-px chains that digitisation leaves across a neck
    k, markers = cv2.connectedComponents(cv2.morphologyEx(core, cv2.MORPH_OPEN, _K3), connectivity=4)
    if k <= 1:
        return np.asarray(markers, np.int32), 0
    cm = np.asarray(markers, np.intp)
    con = cm > 0
    core_peak = np.zeros(k, np.float32)
    np.maximum.at(core_peak, cm[con], dist[con])
    around = np.full(k, np.inf, np.float32)  # the smallest local peak seen from the core
    np.minimum.at(around, cm[con], ref[con])
    strong = core_peak >= np.float32(s.strong_core_fraction) * around
    strong[0] = False
    markers = np.take(label_lut(k, strong), cm)
    n = int(strong.sum())
    if s.marker_growth > 0 and n > 0:
        markers = _grow(markers, fg, np.concatenate([[0.0], core_peak[strong]]), s.marker_growth)
    return markers, n


def _grow(markers: NDArray[np.int32], fg: NDArray[np.uint8], peaks: NDArray[Any],
          growth: float) -> NDArray[np.int32]:
    """Markers grown inside ``fg`` by ``growth`` times their peak distance, each pixel to its
    nearest core (so grown markers never merge): the watershed is left only the band along the
    edges, not the inside of same-colored touching items, where it has no gradient to follow."""
    gap, nearest = cv2.distanceTransformWithLabels((markers == 0).view(np.uint8), cv2.DIST_L2, 5,
                                                   labelType=cv2.DIST_LABEL_PIXEL)
    flat = markers.ravel()
    lut = np.concatenate([[0], flat[np.flatnonzero(flat)]]).astype(np.int32)  # raster order
    owner = np.take(lut, nearest)
    reach = np.take(np.asarray(peaks, np.float32) * np.float32(growth), owner)
    return np.where((fg > 0) & (np.asarray(gap, np.float32) <= reach), owner, 0).astype(np.int32)


def _stand_out(ws: NDArray[np.int32], n: int, lab: NDArray[np.float32], model: NDArray[np.float32],
               band: int, win: NDArray[np.uint8]) -> NDArray[np.float64]:
    """Per label 0..n-1 of ``ws`` (H, W): how far its mean color is from that of the table just
    around it (a ring 2 px to ``band`` px out) over how far it is from the background model's
    mean there: ~1 for an item, well below 1 for a soft patch of shading (whose surroundings
    are nearly its own color).  Read on every other pixel."""
    lf = ws.astype(np.float32)
    owner = np.asarray(cv2.dilate(lf, np.ones((band, band), np.uint8)), np.float32)[::2, ::2]
    ring = ((cv2.dilate(lf, _K5)[::2, ::2] == 0) & (owner > 0) & (win[::2, ::2] > 0)).ravel()
    sub, px, bg = ws[::2, ::2].ravel(), lab[::2, ::2].reshape(-1, 3), model[::2, ::2].reshape(-1, 3)
    ids = owner.ravel()[ring].astype(np.intp)

    def mean(lbl: NDArray[Any], values: NDArray[Any]) -> NDArray[np.float64]:
        count = np.maximum(np.bincount(lbl, minlength=n), 1)
        return np.stack([np.bincount(lbl, weights=values[:, c], minlength=n) / count
                         for c in range(3)], axis=1)

    inner = mean(sub, px)
    return (np.linalg.norm(inner - mean(ids, px[ring]), axis=1)
            / np.maximum(np.linalg.norm(inner - mean(sub, bg), axis=1), 1e-6))


def color_regions(bgr: NDArray[np.uint8], *, settings: ColorPathSettings | None = None,
                  within: NDArray[np.bool_] | None = None) -> tuple[NDArray[np.int32], int]:
    """Items of a flat scene from color: a label image and the number of items.

    Parameters
    ----------
    bgr : (H, W, 3) uint8 BGR image.
    settings : thresholds (defaults: :class:`ColorPathSettings`).
    within : optional (H, W) bool mask; only items inside it are looked for (a table's extent),
        pixels outside are background.

    Returns
    -------
    labels : (H, W) int32, 0 background and 1..n items.
    n : number of items (0 when nothing is found, never an error).
    """
    s = settings or ColorPathSettings()
    image, inside = _check(bgr, within)
    h, w = image.shape[:2]
    none = np.zeros((h, w), np.int32), 0
    # the analysis runs at an integer downscale (OpenCV's fast area path)
    step = max(1, round(float(np.sqrt(h * w)) / s.work_size))
    ww, wh = max(1, w // step), max(1, h // step)
    work = image if step == 1 else cv2.resize(image[:wh * step, :ww * step], (ww, wh),
                                              interpolation=cv2.INTER_AREA)
    win = (np.ones((wh, ww), np.uint8) if inside is None
           else np.ascontiguousarray(inside[:wh * step:step, :ww * step:step]).view(np.uint8))
    size = float(np.sqrt(ww * wh))
    sigma = s.blur_fraction * size
    if sigma >= 0.3:
        work = cv2.GaussianBlur(work, (0, 0), sigma)
    lab = np.asarray(cv2.cvtColor(work, cv2.COLOR_BGR2LAB), np.float32)
    found = _foreground(lab, win, sigma, s)
    if found is None:
        return none
    raw, model = found
    fg = _fill_holes(_morph(raw, cv2.MORPH_CLOSE, s.closing_fraction * size)) & win
    fg = _morph(fg, cv2.MORPH_OPEN, s.opening_fraction * size)
    markers, k = _markers(fg, _odd(s.core_window_fraction * size), s)
    if k == 0:
        return none
    band = _odd(2 * s.band_fraction * size)
    sure_bg = (cv2.dilate(fg, np.ones((band, band), np.uint8)) == 0) | (win == 0)
    seeds = np.where(markers > 0, markers + 1, sure_bg.view(np.uint8)).astype(np.int32)
    ws = np.asarray(cv2.watershed(work, seeds), np.int32) - 1  # 0 background, -2 boundaries
    np.maximum(ws, 0, out=ws)
    areas = label_counts(ws, k + 1) * float(step * step)
    area_ref = h * w if inside is None else max(1, int(np.count_nonzero(inside)))
    keep = (areas >= s.min_area_fraction * h * w) & (areas <= s.max_area_fraction * area_ref)
    keep[0] = False
    if s.edge_contrast > 0:
        keep &= _stand_out(ws, k + 1, lab, model, band, win) >= s.edge_contrast
    n = int(keep.sum())
    if n == 0:
        return none
    labels = np.take(label_lut(k + 1, keep), ws)
    if step > 1:
        labels = np.asarray(cv2.resize(labels, (ww * step, wh * step),
                                       interpolation=cv2.INTER_NEAREST), np.int32)
    if labels.shape != (h, w):  # the last rows and columns the integer downscale left out
        labels = np.asarray(cv2.copyMakeBorder(labels, 0, h - labels.shape[0], 0,
                                               w - labels.shape[1], cv2.BORDER_REPLICATE), np.int32)
    if inside is not None:
        labels[~inside] = 0
    return labels, n
