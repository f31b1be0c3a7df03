"""Tracker settings: one frozen, keyword-only dataclass, and the camera extrinsic file.

Every threshold is a named field whose docstring gives its trade-off.  Distances are metres,
times seconds.  An extrinsic file is a small TOML or JSON document holding a 4x4 row-major
camera-to-world matrix under ``camera_to_world`` (a list of 4 rows or 16 numbers); a JSON
file may also be the bare matrix.
"""

from __future__ import annotations

import json
import math
import tomllib
from dataclasses import dataclass
from enum import StrEnum
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from segmentation.core.errors import ConfigError, ValidationError, describe

__all__ = ["Coordinates", "TrackerMode", "TrackerSettings", "check_pose", "load_extrinsic"]

MATRIX_SIZE = 4
EXTRINSIC_KEY = "camera_to_world"
ROTATION_TOLERANCE = 1e-3
"""Largest deviation of R^T R from identity (and of det R from 1) accepted for a pose."""
DEFAULT_FPS = 15.0


class TrackerMode(StrEnum):
    """Which tracker :func:`~service.tracking.make_tracker_factory` builds."""

    TRACK = "track"  # 3D multi-object tracking with a motion model (the default)
    SEED = "seed"  # the original rule: per class, distance changed by > epsilon between recognitions


class Coordinates(StrEnum):
    """The frame tracks live in (and output centres are given in)."""

    CAMERA = "camera"  # the camera frame: right for a fixed camera (the default)
    WORLD = "world"  # camera-to-world pose per call, else the fixed extrinsic: for moving cameras


def check_pose(pose: object, name: str = "pose") -> NDArray[np.float64]:
    """``pose`` as a (4, 4) float64 rigid camera-to-world matrix, or a ValidationError."""
    try:
        m = np.array(pose, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise ValidationError(name, describe(pose), "a 4x4 camera-to-world matrix") from err
    if m.size == MATRIX_SIZE * MATRIX_SIZE:
        m = m.reshape(MATRIX_SIZE, MATRIX_SIZE)
    if m.shape != (MATRIX_SIZE, MATRIX_SIZE) or not np.isfinite(m).all():
        raise ValidationError(name, describe(pose), "a finite 4x4 camera-to-world matrix")
    r = m[:3, :3]
    rigid = (np.allclose(m[3], (0.0, 0.0, 0.0, 1.0))
             and np.abs(r.T @ r - np.eye(3)).max() <= ROTATION_TOLERANCE
             and abs(float(np.linalg.det(r)) - 1.0) <= ROTATION_TOLERANCE)
    if not rigid:
        raise ValidationError(name, "a non-rigid matrix",
                              "a rotation and translation with last row 0 0 0 1")
    m.flags.writeable = False
    return m


def load_extrinsic(path: str | Path) -> NDArray[np.float64]:
    """The camera-to-world matrix of a TOML or JSON extrinsic file (see the module docstring)."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as err:
        raise ConfigError(f"extrinsic_file: cannot read {p}: {err.strerror}") from err
    try:
        data: Any = json.loads(text) if p.suffix.lower() == ".json" else tomllib.loads(text)
    except (json.JSONDecodeError, tomllib.TOMLDecodeError) as err:
        raise ConfigError(f"extrinsic_file: {p} is not valid {p.suffix.lstrip('.') or 'TOML'}: "
                          f"{err}") from err
    matrix = data.get(EXTRINSIC_KEY) if isinstance(data, dict) else data
    if matrix is None:
        raise ConfigError(f"extrinsic_file: {p} has no '{EXTRINSIC_KEY}' key; accepted: "
                          f"{EXTRINSIC_KEY} = [[r00, r01, r02, tx], ..., [0, 0, 0, 1]]")
    try:
        return check_pose(matrix, f"{p}: {EXTRINSIC_KEY}")
    except ValidationError as err:
        raise ConfigError(str(err)) from err


def _positive(name: str, value: object, *, allow_zero: bool = False) -> None:
    ok = (not isinstance(value, bool) and isinstance(value, (int, float)) and math.isfinite(value)
          and (value >= 0 if allow_zero else value > 0))
    if not ok:
        raise ValidationError(name, describe(value), "a finite number " + (">= 0" if allow_zero else "> 0"))


def _count(name: str, value: object) -> None:
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ValidationError(name, describe(value), "an integer >= 1")


@dataclass(frozen=True, slots=True, kw_only=True)
class TrackerSettings:
    """Everything the tracker decides with.  Distances in metres, times in seconds."""

    mode: TrackerMode = TrackerMode.TRACK
    """``track``: 3D tracking (default); ``seed``: the original per-class rule, to reproduce old runs."""
    coordinates: Coordinates = Coordinates.CAMERA
    """``camera`` for a fixed camera; ``world`` (per-frame pose or extrinsic) for a moving one."""
    extrinsic: tuple[float, ...] = ()
    """Fixed camera-to-world 4x4, 16 numbers row-major (world mode without a pose); empty = none."""
    extrinsic_file: str = ""
    """TOML/JSON file with ``camera_to_world`` (used when ``extrinsic`` is empty); empty = none."""
    world_frame_id: str = "world"
    """``frame_id`` of the output in world mode."""

    # --- association -------------------------------------------------------------------------
    max_speed_m_s: float = 0.5
    """Fastest object expected (velocity prior, gate speed cap); higher follows faster, swaps more."""
    speed_margin_m_s: float = 0.2
    """Gate growth per second unseen beyond the track's speed; higher re-finds, lower steals less."""
    max_jump_m: float = 0.2
    """Cap of the gate's growth while unseen; larger re-finds fast movers, smaller steals less."""
    gate_m: float = 0.06
    """Gate slack for noise and segmentation jitter; larger survives worse data, smaller swaps less."""
    class_penalty_m: float = 0.05
    """Cost when known classes differ (a cost, not a ban); higher separates, lower tolerates flicker."""
    size_penalty_m: float = 0.03
    """Cost per unit log size ratio; higher keeps tracks off fragments, lower tolerates size jitter."""
    miss_cost: float = 0.5
    """Cost (in gates, beyond 1) of leaving a pair unmatched; higher takes doubtful pairs, lower not."""
    lost_cost: float = 0.5
    """Cost (in gates) of a track unseen for max_lost_s; higher favours visible tracks over lost ones."""

    # --- motion model (constant-velocity Kalman filter on position) --------------------------
    accel_sigma_m_s2: float = 0.5
    """Acceleration noise; higher follows starts, stops and turns sooner, lower smooths noise more."""
    noise_floor_m: float = 0.005
    """Position noise of a detection at any range; higher trusts detections less, lower follows them."""

    # --- segmentation changes (a region that grows or shrinks is not motion) -----------------
    resegment_gap: float = 0.3
    """Size change (sum of log ratios) deemed a re-segmentation; lower ignores more, higher fewer."""
    resegment_frames: int = 5
    """Re-segmented frames in a row before adopted; more rides out glitches, fewer adapts sooner."""

    # --- track lifecycle ---------------------------------------------------------------------
    confirm_hits: int = 3
    """Matches before a track is confirmed (gets an id); more rejects flicker, fewer reports sooner."""
    fragment_inside: float = 0.7
    """Box share inside a confirmed track's box that suspects a fragment; lower suspects more."""
    fragment_depth_m: float = 0.05
    """Depth difference under which a contained box is a fragment; larger suspects more."""
    fragment_confirm_hits: int = 15
    """Matches a suspected fragment needs to confirm; more suppresses persistent splits longer."""
    tentative_max_misses: int = 1
    """Misses a tentative track survives; more keeps flickering objects, fewer drops clutter."""
    max_lost_s: float = 1.0
    """Time a confirmed track survives unseen; longer bridges occlusions, shorter forgets sooner."""

    # --- static or dynamic -------------------------------------------------------------------
    epsilon_m: float = 0.05
    """Move from the settled point that makes a track dynamic (the original's 5 cm); smaller is touchier."""
    dynamic_frames: int = 3
    """Updates in a row beyond the threshold before dynamic; more ignores bursts, fewer reacts sooner."""
    settle_frames: int = 10
    """Measurements averaged into the settled point; more is steadier, fewer lags slow movers less."""
    still_radius_m: float = 0.02
    """Radius a dynamic track must stay within to be still; larger settles sooner, calls slow movers still."""
    still_time_s: float = 1.5
    """Still time before dynamic returns to static (re-settling there); longer is surer, shorter quicker."""
    noise_at_1m_m: float = 0.01
    """Depth noise of a detection at 1 m, growing with z²; higher smooths and raises thresholds at range."""
    noise_sigmas: float = 4.0
    """Threshold and gate are at least this many noise sigmas; more is safer at range, fewer touchier."""

    # --- time --------------------------------------------------------------------------------
    nominal_dt_s: float = 1.0 / DEFAULT_FPS
    """Time between frames assumed when stamps do not advance."""

    def __post_init__(self) -> None:
        for name, enum_type in (("mode", TrackerMode), ("coordinates", Coordinates)):
            value = getattr(self, name)
            try:
                object.__setattr__(self, name, enum_type(value))
            except ValueError as err:
                raise ValidationError(name, describe(value),
                                      "one of " + ", ".join(m.value for m in enum_type)) from err
        if self.extrinsic:
            m = check_pose(self.extrinsic, "extrinsic")
            object.__setattr__(self, "extrinsic", tuple(float(v) for v in m.ravel()))
        if not isinstance(self.extrinsic_file, str):
            raise ValidationError("extrinsic_file", describe(self.extrinsic_file), "a path string")
        if not isinstance(self.world_frame_id, str) or not self.world_frame_id:
            raise ValidationError("world_frame_id", describe(self.world_frame_id), "a non-empty string")
        for name in ("max_speed_m_s", "speed_margin_m_s", "gate_m", "max_jump_m", "max_lost_s",
                     "epsilon_m", "still_radius_m", "still_time_s", "noise_sigmas", "nominal_dt_s",
                     "accel_sigma_m_s2", "noise_floor_m"):
            _positive(name, getattr(self, name))
        for name in ("class_penalty_m", "size_penalty_m", "noise_at_1m_m", "fragment_depth_m",
                     "miss_cost", "lost_cost", "resegment_gap"):
            _positive(name, getattr(self, name), allow_zero=True)
        _positive("fragment_inside", self.fragment_inside)
        if self.fragment_inside > 1.0:
            raise ValidationError("fragment_inside", self.fragment_inside, "a share in (0, 1]")
        for name in ("confirm_hits", "fragment_confirm_hits", "tentative_max_misses",
                     "dynamic_frames", "settle_frames", "resegment_frames"):
            _count(name, getattr(self, name))

    def fixed_extrinsic(self) -> NDArray[np.float64] | None:
        """The fixed camera-to-world matrix (``extrinsic``, else ``extrinsic_file``), or None."""
        if self.extrinsic:
            return check_pose(self.extrinsic, "extrinsic")
        if self.extrinsic_file:
            return load_extrinsic(self.extrinsic_file)
        return None
