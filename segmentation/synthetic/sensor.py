"""Sensor degradations: Kinect-like depth noise and holes, lighting drift and image noise.

Depth: Gaussian noise with sigma = ``depth_noise_at_1m * z**2``, quantisation, NaN outside
the sensor range, NaN bands at depth discontinuities, NaN blobs on dark (IR-absorbing)
surfaces and sparse random dropouts.  Colour: global gain and warm/cool drift, optical blur
and Gaussian noise, then 8-bit BGR.
"""

from __future__ import annotations

import cv2
import numpy as np
from numpy.typing import NDArray

from segmentation.synthetic.config import SceneConfig

__all__ = ["depth_edges", "sensor_color", "sensor_depth"]

F32 = NDArray[np.float32]
F64 = NDArray[np.float64]
Mask = NDArray[np.bool_]
FAR_STANDIN_M = 1000.0
"""Depth given to pixels that see nothing, so their borders count as discontinuities."""
BLOB_CELL_PX = 6
"""Size (px) of the hole blobs on dark surfaces."""
LEVELS = 255.0
"""8-bit full scale."""


def depth_edges(depth: F64, jump: float) -> Mask:
    """Pixels on either side of a step to a 4-neighbour larger than ``jump`` at 1 m.

    The step is measured in inverse depth (disparity, what a structured-light sensor
    sees): |1/z1 - 1/z2| > jump / 1 m², i.e. ``jump * z**2`` metres at depth z, so steep
    but continuous surfaces far away do not count.
    """
    inv = np.where(np.isfinite(depth) & (depth > 0), 1.0 / np.where(depth > 0, depth, 1.0),
                   1.0 / FAR_STANDIN_M)
    out = np.zeros(inv.shape, dtype=bool)
    dh = np.abs(inv[:, 1:] - inv[:, :-1]) > jump
    dv = np.abs(inv[1:, :] - inv[:-1, :]) > jump
    out[:, 1:] |= dh
    out[:, :-1] |= dh
    out[1:, :] |= dv
    out[:-1, :] |= dv
    return out


def _dark_blobs(absorbing: Mask, fraction: float, rng: np.random.Generator) -> Mask:
    """``fraction`` of the ``absorbing`` pixels, grouped in smooth blobs."""
    h, w = absorbing.shape
    coarse = rng.random((h // BLOB_CELL_PX + 2, w // BLOB_CELL_PX + 2), dtype=np.float32)
    field = cv2.resize(coarse, (w, h), interpolation=cv2.INTER_LINEAR)
    if fraction <= 0.0 or not absorbing.any():
        return np.zeros(absorbing.shape, dtype=bool)
    cut = float(np.quantile(field[absorbing], min(fraction, 1.0)))
    return np.asarray(absorbing & (field <= cut))


def sensor_depth(depth: F64, absorbing: Mask, cfg: SceneConfig, rng: np.random.Generator) -> F32:
    """Noisy float32 metres with NaN holes from the noiseless z-depth (inf = nothing)."""
    h, w = depth.shape
    finite = np.isfinite(depth)
    z = np.where(finite, depth, 0.0)
    noise = rng.standard_normal((h, w), dtype=np.float32)
    noisy = z + noise * (cfg.depth_noise_at_1m * z * z)
    if cfg.depth_quantum_m > 0.0:
        noisy = np.round(noisy / cfg.depth_quantum_m) * cfg.depth_quantum_m
    holes = ~finite | (depth < cfg.min_range_m) | (depth > cfg.max_range_m)
    band = int(rng.integers(cfg.edge_band_px[0], cfg.edge_band_px[1] + 1))
    edge_draw = rng.random((h, w), dtype=np.float32)
    if band > 0 and cfg.edge_hole_probability > 0.0:
        edges = depth_edges(depth, cfg.edge_jump_m)
        if band > 1:
            cross = cv2.getStructuringElement(cv2.MORPH_CROSS, (3, 3))
            edges = cv2.dilate(edges.astype(np.uint8), cross, iterations=band - 1) > 0
        holes |= edges & (edge_draw < cfg.edge_hole_probability)
    holes |= _dark_blobs(absorbing, cfg.dark_hole_fraction, rng)
    holes |= rng.random((h, w), dtype=np.float32) < cfg.random_hole_fraction
    out = noisy.astype(np.float32)
    out[holes | (out <= 0.0)] = np.nan
    return out


def sensor_color(linear: F32, gain: float, temperature: float, cfg: SceneConfig,
                 rng: np.random.Generator) -> NDArray[np.uint8]:
    """8-bit BGR from linear 0..1 colour: gain, blue/red drift, blur, noise."""
    tint = np.array([gain * (1.0 + temperature), gain, gain * (1.0 - temperature)],
                    dtype=np.float32)
    img = linear * tint[None, None, :] * np.float32(LEVELS)
    if cfg.blur_sigma_px > 0.0:
        img = np.asarray(cv2.GaussianBlur(img, (0, 0), cfg.blur_sigma_px), dtype=np.float32)
    if cfg.image_noise_sigma > 0.0:
        img += rng.standard_normal(img.shape, dtype=np.float32) * np.float32(cfg.image_noise_sigma)
    return np.asarray(np.clip(img + 0.5, 0.0, LEVELS), dtype=np.uint8)
