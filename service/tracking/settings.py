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

from segmentation.errors import ConfigError, ValidationError, describe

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
    """``track`` (3D tracking, the default) or ``seed`` (the original per-class rule, for old runs)."""
    coordinates: Coordinates = Coordinates.CAMERA
    """``camera`` frame, or ``world`` (needs a per-frame pose or an extrinsic) for moving cameras."""
    extrinsic: tuple[float, ...] = ()
    """Fixed 4x4 camera-to-world matrix, 16 numbers row-major; empty = none (world mode falls
    back to it when a frame carries no pose)."""
    extrinsic_file: str = ""
    """A TOML/JSON file with the fixed extrinsic (``camera_to_world``); used when ``extrinsic`` is empty."""
    world_frame_id: str = "world"
    """``frame_id`` of output detections in world mode."""

    # --- association ---------------------------------------------------------------------
    max_speed_m_s: float = 0.5
    """Fastest object expected (the prior of a new track's velocity, and a cap of the speed the
    gate allows); higher follows faster objects, but lets a track jump to a neighbour."""
    speed_margin_m_s: float = 0.2
    """Speed beyond its filtered one a track may have gained while unseen: the gate grows by
    (speed + this) times the time unseen; higher re-finds objects that start moving while
    hidden, lower keeps a lost still object off things passing nearby."""
    max_jump_m: float = 0.2
    """Cap of that growth after a long loss; larger re-finds fast movers, smaller steals less."""
    gate_m: float = 0.06
    """Gate slack for measurement noise and segmentation jitter (raised to ``noise_sigmas`` sigmas
    of the depth noise at range); larger survives worse measurements, smaller swaps fewer."""
    class_penalty_m: float = 0.05
    """Cost added when a track's class and a detection's differ (neither unknown); higher keeps
    neighbours of different classes apart, lower tolerates classifier flicker (never forbids)."""
    size_penalty_m: float = 0.03
    """Cost per unit log-ratio of metric width and height (track vs detection); higher keeps a
    whole object's track off its fragments, lower tolerates segmentation that grows and shrinks."""

    miss_cost: float = 0.5
    """Cost of leaving a track and a detection unmatched, in gates beyond 1 (a pair costs its
    distance plus penalties over its gate); higher takes doubtful pairs (other class or size)
    rather than start a new track, lower prefers a new track."""

    lost_cost: float = 0.5
    """Extra cost (in gates) of a track unseen for max_lost_s, growing linearly with the time
    unseen; higher lets visible tracks keep their detections against lost ones coasting on their
    velocity, lower re-finds lost tracks more eagerly."""

    # --- motion model (constant-velocity Kalman filter on position) --------------------------
    accel_sigma_m_s2: float = 0.5
    """How sharply objects may change velocity (white acceleration, 1 sigma); higher follows
    starts, stops and turns sooner, lower smooths depth noise more."""
    noise_floor_m: float = 0.005
    """Position noise (1 sigma) of a detection at any range (segmentation jitter); higher trusts
    each detection less, lower follows it more closely."""

    resegment_gap: float = 0.3
    """A detection whose metric width and height differ from the track's by more than this (sum
    of |log ratios|) is another segmentation of the object: it does not move the track; lower
    ignores more glitches (and some real moves), higher lets segmentation changes look like motion."""
    resegment_frames: int = 5
    """Inconsistent detections in a row after which the track adopts the new segmentation (its
    centroid jump still not counted as motion); more rides out longer glitches, fewer adapts sooner."""

    # --- track lifecycle ------------------------------------------------------------------
    confirm_hits: int = 3
    """Matched frames before a track is confirmed and gets an id; more rejects flicker, fewer
    reports sooner."""
    fragment_inside: float = 0.7
    """A new detection whose 2D box lies this much (area share) inside a confirmed track's box, at
    a similar depth, is a suspected fragment; lower suspects more, 1 suspects only full containment."""
    fragment_depth_m: float = 0.05
    """Depth difference under which a contained detection counts as a fragment (farther is a
    separate object in front or behind); larger suspects more."""
    fragment_confirm_hits: int = 15
    """Matched frames a suspected fragment needs to be confirmed (flickering fragments never get
    there, a real object next to another does, later); more suppresses persistent splits."""
    tentative_max_misses: int = 1
    """Misses a tentative track survives; more keeps flickering objects, fewer drops clutter."""
    max_lost_s: float = 1.0
    """How long a confirmed track survives unseen (keeping its id); longer bridges occlusions,
    shorter forgets objects that left sooner."""

    # --- static or dynamic ----------------------------------------------------------------
    epsilon_m: float = 0.05
    """Displacement from where a track settled that makes it dynamic (the original's 5 cm);
    smaller catches smaller moves, but noise comes closer."""
    dynamic_frames: int = 3
    """Consecutive updates beyond the threshold before dynamic; more ignores noise bursts and
    segmentation glitches, fewer reacts sooner."""
    settle_frames: int = 10
    """Measurements averaged into the point a track settles at; more gives a steadier point
    under noise, fewer lets a slow mover's first steps shift it less."""
    still_radius_m: float = 0.02
    """A dynamic track is still while it stays within this of one point; larger returns to
    static sooner, but calls slow movers still."""
    still_time_s: float = 1.5
    """Still time before a dynamic track returns to static (and re-settles there); longer is
    surer, shorter reacts sooner."""
    noise_at_1m_m: float = 0.01
    """Depth noise (1 sigma) of a detection at 1 m, growing with z² (Kinect-like); sets the filter's
    smoothing and raises threshold and gate at range so noise never flips a still object."""
    noise_sigmas: float = 4.0
    """The dynamic threshold (and the gate slack) is at least this many sigmas of the noise;
    more is safer at range, fewer detects smaller moves far away."""

    # --- time -------------------------------------------------------------------------------
    nominal_dt_s: float = 1.0 / DEFAULT_FPS
    """Time between frames assumed when stamps do not advance (0 or repeated stamps)."""

    def __post_init__(self) -> None:
        for name, enum_type in (("mode", TrackerMode), ("coordinates", Coordinates)):
            value = getattr(self, name)
            try:
                object.__setattr__(self, name, enum_type(value))
            except ValueError as err:
                raise ValidationError(name, describe(value),
                                      "one of " + ", ".join(m.value for m in enum_type)) from err
        if self.extrinsic:
            object.__setattr__(self, "extrinsic", tuple(float(v) for v in self.extrinsic))
            check_pose(self.extrinsic, "extrinsic")
        if not isinstance(self.extrinsic_file, str):
            raise ValidationError("extrinsic_file", describe(self.extrinsic_file), "a path string")
        if not isinstance(self.world_frame_id, str) or not self.world_frame_id:
            raise ValidationError("world_frame_id", describe(self.world_frame_id), "a non-empty string")
        for name in ("max_speed_m_s", "speed_margin_m_s", "gate_m", "max_jump_m", "max_lost_s", "epsilon_m",
                     "still_radius_m", "still_time_s", "noise_sigmas", "nominal_dt_s",
                     "accel_sigma_m_s2"):
            _positive(name, getattr(self, name))
        for name in ("class_penalty_m", "size_penalty_m", "noise_at_1m_m", "fragment_depth_m",
                     "miss_cost", "lost_cost", "noise_floor_m", "resegment_gap"):
            _positive(name, getattr(self, name), allow_zero=True)
        _positive("fragment_inside", self.fragment_inside)
        if self.fragment_inside > 1.0:
            raise ValidationError("fragment_inside", self.fragment_inside, "a share in (0, 1]")
        for name in ("confirm_hits", "fragment_confirm_hits", "tentative_max_misses", "dynamic_frames",
                     "settle_frames", "resegment_frames"):
            _count(name, getattr(self, name))

    def fixed_extrinsic(self) -> NDArray[np.float64] | None:
        """The fixed camera-to-world matrix (``extrinsic``, else ``extrinsic_file``), or None."""
        if self.extrinsic:
            return check_pose(self.extrinsic, "extrinsic")
        if self.extrinsic_file:
            return load_extrinsic(self.extrinsic_file)
        return None
