"""Registered RGB-D frames: color, depth in metres aligned to color, and pinhole intrinsics.

``Frame`` is the boundary type every stage takes.  It is frozen, validates itself and
holds read-only arrays, so no stage can mutate what another stage sees.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any

import numpy as np
from numpy.typing import NDArray

from segmentation.core.errors import ValidationError, describe

__all__ = [
    "ChannelOrder",
    "DepthUnit",
    "Frame",
    "Intrinsics",
    "depth_to_metres",
    "radial_to_z",
    "z_to_radial",
]

ColorImage = NDArray[np.uint8]
DepthImage = NDArray[np.float32]


class ChannelOrder(StrEnum):
    """Channel order of a color image."""

    BGR = "bgr"
    RGB = "rgb"


class DepthUnit(StrEnum):
    """How raw depth values map to metres."""

    M = "m"  # float metres
    MM = "mm"  # uint16 millimetres (Kinect v1/v2, RealSense, Astra, PNG/PGM files)
    TUM = "tum"  # uint16, metres = value / 5000 (TUM RGB-D benchmark)

    @property
    def scale(self) -> float:
        """Metres per raw unit."""
        return {DepthUnit.M: 1.0, DepthUnit.MM: 0.001, DepthUnit.TUM: 1.0 / 5000.0}[self]


def _finite_positive(name: str, value: float) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
        raise ValidationError(name, describe(value), "a finite number > 0")
    v = float(value)
    if not math.isfinite(v) or v <= 0.0:
        raise ValidationError(name, v, "a finite number > 0")
    return v


def _finite(name: str, value: float) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
        raise ValidationError(name, describe(value), "a finite number")
    v = float(value)
    if not math.isfinite(v):
        raise ValidationError(name, v, "a finite number")
    return v


MAX_FOCAL_PER_SIDE = 1000.0
"""A focal length longer than this many times the image's longer side is no camera (a field of
view under 0.06 degrees); it would put every point at one spot, and huge values overflow."""
PRINCIPAL_MARGIN = 1.0
"""The principal point may lie this many image sizes outside the image (crops, shifted
sensors); farther is a wrong calibration, and huge values overflow the 3D points."""


@dataclass(frozen=True, slots=True)
class Intrinsics:
    """Pinhole camera intrinsics in pixels, for an image of ``width`` x ``height``.

    ``distortion`` holds OpenCV-ordered coefficients (k1, k2, p1, p2[, k3[, ...]]), or is
    empty for an undistorted (rectified) image.
    """

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int
    distortion: tuple[float, ...] = ()

    def __post_init__(self) -> None:
        object.__setattr__(self, "fx", _finite_positive("intrinsics.fx", self.fx))
        object.__setattr__(self, "fy", _finite_positive("intrinsics.fy", self.fy))
        object.__setattr__(self, "cx", _finite("intrinsics.cx", self.cx))
        object.__setattr__(self, "cy", _finite("intrinsics.cy", self.cy))
        for name in ("width", "height"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or int(v) <= 0:
                raise ValidationError(f"intrinsics.{name}", describe(v), "an integer > 0")
            object.__setattr__(self, name, int(v))
        side = max(self.width, self.height)
        for name, size in (("fx", side), ("fy", side)):
            if getattr(self, name) > MAX_FOCAL_PER_SIDE * size:
                raise ValidationError(f"intrinsics.{name}", getattr(self, name),
                                      f"at most {MAX_FOCAL_PER_SIDE:g} x the image's longer side "
                                      f"({MAX_FOCAL_PER_SIDE * size:g} px)")
        for name, size in (("cx", self.width), ("cy", self.height)):
            v = getattr(self, name)
            if not -PRINCIPAL_MARGIN * size <= v <= (1 + PRINCIPAL_MARGIN) * size:
                raise ValidationError(f"intrinsics.{name}", v,
                                      f"{-PRINCIPAL_MARGIN * size:g} to {(1 + PRINCIPAL_MARGIN) * size:g} "
                                      f"px (the principal point at most one image size outside it)")
        dist = tuple(_finite(f"intrinsics.distortion[{i}]", d) for i, d in enumerate(self.distortion))
        if len(dist) not in (0, 4, 5, 8, 12, 14):
            raise ValidationError(
                "intrinsics.distortion", f"{len(dist)} coefficients", "0, 4, 5, 8, 12 or 14 (OpenCV)"
            )
        object.__setattr__(self, "distortion", dist)

    @property
    def matrix(self) -> NDArray[np.float64]:
        """The 3x3 camera matrix K."""
        return np.array(
            [[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]], dtype=np.float64
        )

    @classmethod
    def from_matrix(
        cls, k: NDArray[np.floating[Any]], *, width: int, height: int,
        distortion: tuple[float, ...] = (),
    ) -> Intrinsics:
        """Build from a 3x3 camera matrix."""
        m = np.asarray(k, dtype=np.float64)
        if m.shape != (3, 3):
            raise ValidationError("intrinsics.matrix", describe(m), "a 3x3 matrix")
        return cls(float(m[0, 0]), float(m[1, 1]), float(m[0, 2]), float(m[1, 2]),
                   width, height, distortion)

    @classmethod
    def parse(cls, text: str, *, width: int, height: int) -> Intrinsics:
        """Parse ``"FX,FY,CX,CY"`` (the CLI form)."""
        parts = [p.strip() for p in text.split(",")]
        if len(parts) != 4:
            raise ValidationError("intrinsics", repr(text), "four comma-separated numbers FX,FY,CX,CY")
        try:
            fx, fy, cx, cy = (float(p) for p in parts)
        except ValueError as err:
            raise ValidationError("intrinsics", repr(text), "four numbers FX,FY,CX,CY") from err
        return cls(fx, fy, cx, cy, width, height)

    def scaled(self, width: int, height: int) -> Intrinsics:
        """The same camera for an image resized to ``width`` x ``height``."""
        sx, sy = width / self.width, height / self.height
        return Intrinsics(self.fx * sx, self.fy * sy, (self.cx + 0.5) * sx - 0.5,
                          (self.cy + 0.5) * sy - 0.5, width, height, self.distortion)

    def deproject(
        self, u: NDArray[np.floating[Any]], v: NDArray[np.floating[Any]], z: NDArray[np.floating[Any]]
    ) -> NDArray[np.float64]:
        """Pixel coordinates and z-depth (metres) to camera-frame points, shape (n, 3).

        With ``distortion``, the pixels are undistorted first (``cv2.undistortPoints``), so a
        point seen near the corner of a distorted image lands where it is in the world.
        """
        zz = np.asarray(z, dtype=np.float64)
        uu = np.asarray(u, dtype=np.float64)
        vv = np.asarray(v, dtype=np.float64)
        if self.distortion and uu.size:
            xn, yn = self._undistorted(uu, vv)
        else:
            xn, yn = (uu - self.cx) / self.fx, (vv - self.cy) / self.fy
        return np.stack([xn * zz, yn * zz, zz], axis=-1)

    def _undistorted(self, u: NDArray[np.float64], v: NDArray[np.float64]
                     ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Normalised image coordinates (x/z, y/z) of distorted pixels; NaN stays NaN."""
        import cv2  # only for distorted cameras

        shape = np.broadcast_shapes(u.shape, v.shape)
        uv = np.stack(np.broadcast_arrays(u, v), axis=-1).reshape(-1, 1, 2)
        ok = np.isfinite(uv).all(axis=2).ravel()
        out = np.full((uv.shape[0], 2), np.nan)
        if ok.any():
            k = np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])
            out[ok] = cv2.undistortPoints(uv[ok], k, np.asarray(self.distortion, np.float64)).reshape(-1, 2)
        return out[:, 0].reshape(shape), out[:, 1].reshape(shape)

    def project(self, points: NDArray[np.floating[Any]]) -> NDArray[np.float64]:
        """Camera-frame points (n, 3) to pixel coordinates (n, 2); no distortion applied."""
        p = np.asarray(points, dtype=np.float64)
        return np.stack([p[:, 0] / p[:, 2] * self.fx + self.cx,
                         p[:, 1] / p[:, 2] * self.fy + self.cy], axis=-1)

    def to_dict(self) -> dict[str, Any]:
        return {"fx": self.fx, "fy": self.fy, "cx": self.cx, "cy": self.cy,
                "width": self.width, "height": self.height, "distortion": list(self.distortion)}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Intrinsics:
        missing = [k for k in ("fx", "fy", "cx", "cy", "width", "height") if k not in data]
        if missing:
            raise ValidationError("intrinsics", f"keys {sorted(data)}", f"also {missing}")
        return cls(data["fx"], data["fy"], data["cx"], data["cy"], data["width"], data["height"],
                   tuple(data.get("distortion", ())))


def _normalised_rays(intr: Intrinsics) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    u = (np.arange(intr.width, dtype=np.float64) - intr.cx) / intr.fx
    v = (np.arange(intr.height, dtype=np.float64) - intr.cy) / intr.fy
    return u[None, :], v[:, None]


def radial_to_z(radial: NDArray[np.floating[Any]], intr: Intrinsics) -> DepthImage:
    """Radial distance along each pixel's ray (time-of-flight) to z-depth: z = d / ||(xn, yn, 1)||."""
    d = np.asarray(radial, dtype=np.float32)
    if d.shape != (intr.height, intr.width):
        raise ValidationError("radial", describe(d), f"shape {(intr.height, intr.width)}")
    xn, yn = _normalised_rays(intr)
    return (d / np.sqrt(xn * xn + yn * yn + 1.0)).astype(np.float32)


def z_to_radial(z: NDArray[np.floating[Any]], intr: Intrinsics) -> DepthImage:
    """Inverse of :func:`radial_to_z`."""
    d = np.asarray(z, dtype=np.float32)
    if d.shape != (intr.height, intr.width):
        raise ValidationError("z", describe(d), f"shape {(intr.height, intr.width)}")
    xn, yn = _normalised_rays(intr)
    return (d * np.sqrt(xn * xn + yn * yn + 1.0)).astype(np.float32)


def depth_to_metres(raw: NDArray[Any], unit: DepthUnit | str | float) -> DepthImage:
    """Convert raw depth (uint16 in a unit, or float metres) to float32 metres, 0 -> NaN.

    ``unit`` is a :class:`DepthUnit`, its name, or a number of metres per raw unit.
    """
    arr = np.asarray(raw)
    if arr.ndim != 2:
        raise ValidationError("depth", describe(arr), "a 2-D (H, W) image")
    if isinstance(unit, bool) or not isinstance(unit, (int, float, str)):
        raise ValidationError("depth_unit", repr(unit), "a DepthUnit name or metres per raw unit")
    if isinstance(unit, (int, float)):
        scale = _finite_positive("depth_scale", unit)
    else:
        try:
            scale = DepthUnit(unit).scale
        except ValueError as err:
            raise ValidationError(
                "depth_unit", repr(unit), "one of " + ", ".join(u.value for u in DepthUnit)
            ) from err
    if arr.dtype.kind not in "uif":
        raise ValidationError("depth", describe(arr), "uint16, uint32, int or float values")
    if arr.dtype.kind == "u":  # the sensor case: no negatives, no NaN or inf; one pass
        out: DepthImage = np.multiply(arr, np.float32(scale), dtype=np.float32)
        np.copyto(out, np.float32(np.nan), where=arr == 0)
        return out
    out = arr.astype(np.float32) * np.float32(scale)
    out[~(out > 0)] = np.nan  # zero, negative-as-invalid and NaN are all "no reading"
    out[np.isinf(out)] = np.nan
    return out


def _readonly(a: NDArray[Any]) -> NDArray[Any]:
    view = a.view()
    view.flags.writeable = False
    return view


@dataclass(frozen=True, slots=True)
class Frame:
    """One registered RGB-D frame.

    color: (H, W, 3) uint8 in ``channel_order``; depth: (H, W) float32 metres aligned to
    color, where 0 or NaN means no reading; intrinsics of the color camera.
    """

    color: ColorImage
    depth: DepthImage
    intrinsics: Intrinsics
    channel_order: ChannelOrder = ChannelOrder.BGR
    timestamp_ns: int = 0
    sequence: int = 0
    source: str = "default"
    pose: NDArray[np.float64] | None = field(default=None, compare=False)

    def __post_init__(self) -> None:
        color, depth = self.color, self.depth
        if not isinstance(color, np.ndarray) or color.dtype != np.uint8 or color.ndim != 3 \
                or color.shape[2] != 3:
            raise ValidationError("color", describe(color), "an (H, W, 3) uint8 array")
        if not isinstance(depth, np.ndarray) or depth.ndim != 2:
            raise ValidationError("depth", describe(depth), "an (H, W) float32 array in metres")
        if depth.dtype != np.float32:
            raise ValidationError(
                "depth", describe(depth),
                "float32 metres (convert raw sensor values with depth_to_metres)")
        if depth.shape != color.shape[:2]:
            raise ValidationError("depth", f"shape {depth.shape}",
                                  f"the color image's shape {color.shape[:2]} (registered depth)")
        if not isinstance(self.intrinsics, Intrinsics):
            raise ValidationError("intrinsics", describe(self.intrinsics), "an Intrinsics")
        h, w = color.shape[:2]
        if (self.intrinsics.width, self.intrinsics.height) != (w, h):
            raise ValidationError(
                "intrinsics", f"size {self.intrinsics.width}x{self.intrinsics.height}",
                f"the image size {w}x{h}")
        # NaN-ignoring extremes: one cheap pass; the count only on the error path
        if depth.size and (np.fmin.reduce(depth, axis=None) < 0
                           or np.fmax.reduce(depth, axis=None) == np.inf):
            with np.errstate(invalid="ignore"):
                bad = np.isinf(depth) | (depth < 0)
            raise ValidationError("depth", f"{int(bad.sum())} negative or infinite values",
                                  "metres >= 0, with 0 or NaN for no reading")
        try:
            order = ChannelOrder(self.channel_order)
        except ValueError as err:
            raise ValidationError("channel_order", repr(self.channel_order), "'bgr' or 'rgb'") from err
        object.__setattr__(self, "channel_order", order)
        for name in ("timestamp_ns", "sequence"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 0:
                raise ValidationError(name, describe(v), "an integer >= 0")
            object.__setattr__(self, name, int(v))
        if not isinstance(self.source, str) or not self.source:
            raise ValidationError("source", describe(self.source), "a non-empty string")
        if self.pose is not None:
            pose = np.asarray(self.pose, dtype=np.float64)
            if pose.shape != (4, 4) or not np.isfinite(pose).all():
                raise ValidationError("pose", describe(self.pose), "a finite 4x4 camera-to-world matrix")
            object.__setattr__(self, "pose", _readonly(pose))
        object.__setattr__(self, "color", _readonly(color))
        object.__setattr__(self, "depth", _readonly(depth))

    @property
    def shape(self) -> tuple[int, int]:
        """(height, width)."""
        return (int(self.color.shape[0]), int(self.color.shape[1]))

    def bgr(self) -> ColorImage:
        """The color image in BGR order (OpenCV's)."""
        return self.color if self.channel_order is ChannelOrder.BGR else self.color[:, :, ::-1]

    def valid_depth(self) -> NDArray[np.bool_]:
        """Pixels with a depth reading."""
        return np.asarray(self.depth > 0)  # NaN compares False

    @classmethod
    def from_raw(
        cls, color: ColorImage, depth: NDArray[Any], intrinsics: Intrinsics, *,
        depth_unit: DepthUnit | str | float = DepthUnit.MM,
        channel_order: ChannelOrder = ChannelOrder.BGR, timestamp_ns: int = 0,
        sequence: int = 0, source: str = "default",
    ) -> Frame:
        """Build a frame from raw sensor depth in ``depth_unit``."""
        return cls(np.ascontiguousarray(color), depth_to_metres(depth, depth_unit), intrinsics,
                   channel_order, timestamp_ns, sequence, source)
