"""Settings of the ``rgbd`` preset (:mod:`segmentation.rgbd`), each with its trade-off."""

from __future__ import annotations

from dataclasses import dataclass, field

from segmentation.colorpath import ColorPathSettings
from segmentation.core.errors import ValidationError
from segmentation.objects3d import ObjectsSettings
from segmentation.plane import PlaneSettings
from segmentation.seed import ORIGINAL_MARGIN_FRACTION
from segmentation.supports import SupportSettings

__all__ = ["RgbdSettings"]


@dataclass(frozen=True, slots=True, kw_only=True)
class RgbdSettings:
    """Settings of the ``rgbd`` preset (defaults suit Kinect-class sensors at 0.4-5 m)."""

    min_depth_m: float = 0.4
    """Nearer readings are ignored; sensors return garbage below their near range."""
    max_depth_m: float = 5.0
    """Farther readings are ignored; noise grows with the square of depth."""
    min_height_m: float = 0.006
    """Foreground starts this high above the plane (plus noise); lower finds flat objects and
    more noise."""
    max_height_m: float = 1.5
    """Points higher above their support are background (walls, people); raise for tall
    objects (a wardrobe), lower to cut off more of the room above a table."""
    edge_jump_m: float = 0.025
    """A depth step larger than this (plus noise) between neighbours separates surfaces."""
    core_fraction: float = 0.45
    """Markers are the parts of a foreground blob deeper than this fraction of its peak
    distance-to-edge; higher splits touching objects more eagerly and over-splits elongated ones."""
    crease_m: float = 0.004
    """A pixel this much (plus noise) farther than its neighbourhood mean is a concave crease
    between touching objects; lower splits more (and noisy surfaces), 0 disables."""
    crease_window_px: int = 7
    """Neighbourhood of the crease test (depth-analysis pixels)."""
    core_window_px: int = 27
    """Neighbourhood (depth-analysis pixels) of the local distance peak; larger merges small
    objects into big neighbours, smaller over-splits big ones."""
    strong_core_fraction: float = 0.5
    """A core's peak must reach this fraction of the largest distance around it; lower splits
    more (dents of irregular blobs become objects), higher merges touching objects."""
    color_distance: float = 4.0
    """Missing-depth pixels this many robust deviations from the support color are object
    cues; lower catches faint objects and more shadows."""
    cue_ring_support: float = 0.5
    """A color-cue blob must be ringed by support or foreground this much (it lies on the table);
    lower accepts blobs at the edge of the view, and far background."""
    min_area_fraction: float = 3e-4
    """Regions smaller than this fraction of the image are dropped (noise vs small objects)."""
    max_object_width_m: float = 2.5
    """An object wider than this (its box at its median depth) is a room's wall with what
    touches it, and goes back to its watershed pieces; lower splits sofas and benches."""
    max_area_fraction: float = 0.5
    """Regions larger than this fraction are background surfaces, not objects."""
    min_valid_fraction: float = 0.1
    """Regions with less valid depth than this cannot be measured and are dropped."""
    margin_fraction: float = ORIGINAL_MARGIN_FRACTION
    """Crop-square margin as a fraction of image width (the original's 75 px at 1920)."""
    work_width: int = 640
    """Frames wider than this are segmented downscaled to it; smaller is faster, coarser."""
    depth_step: int = 2
    """Depth analysis (plane, foreground, markers) uses every n-th pixel; the watershed refines
    boundaries at full working resolution. 1 is exact and slower."""
    max_base_height_m: float = 0.08
    """Objects must reach down to this height above the plane somewhere (they stand on it);
    raise it to keep stacked or overhanging objects, lower it to reject more background."""
    foot_height_m: float = 0.05
    """A piece of a 3D component that reaches down to within this of the component's bottom
    stands on its own; pieces that do not are parts of their neighbour (a mug's rim, a
    chair's back).  Higher splits more, lower keeps occluded objects with their neighbour."""
    split_min_evidence: float = 0.5
    """Two standing pieces of one 3D component stay two objects when this share of the
    boundary between them is a depth step or a crease; higher keeps more objects whole
    (a chair, a drill) and merges more touching objects."""
    split_min_color_lab: float = 25.0
    """...or when their mean colors lie this far apart (Lab); lower splits more objects that
    touch and more objects made of differently colored parts (a drill, a motorcycle)."""
    base_fraction: float = 0.02
    """Fraction of a region's measured pixels that must lie below ``max_base_height_m``."""
    unknown_band_px: int = 3
    """Width (depth-analysis pixels) of the band around the depth foreground that the color
    watershed decides; wider recovers more of an object's low edge, and leaks more on texture."""
    cue_band_px: int = 6
    """How far (depth-analysis pixels) beyond the band missing-depth, non-support-colored pixels
    stay undecided for the color watershed; wider recovers dark object sides, costs time."""
    above_fraction: float = 0.3
    """Fraction of a region's measured pixels that must stand above the plane; higher rejects
    more table-coloured spill, lower keeps objects whose depth is mostly missing."""
    support_min_up: float = 0.25
    """A plane whose normal points up the image (-y) at least this much is a support (table,
    floor) that objects stand on; a steeper one is a backdrop (wall) that they stand before.
    Assumes the camera is not rolled more than about 75 degrees."""
    pose_up_max_deg: float = 25.0
    """With a camera pose (world z up), a plane whose normal lies within this angle of 'up'
    is a support, whatever the camera's roll; wider takes ramps and sloped tables too."""
    backdrop_min_points: int = 40
    """A wall behind the table needs this many sampled points above the table; fewer finds
    small walls and risks removing a large box face."""
    backdrop_min_extent_m: float = 0.6
    """...and must span this wide (m); objects are smaller than this."""
    backdrop_max_cos: float = 0.35
    """...and stand within about 70 degrees of perpendicular to the table."""
    backdrop_min_coverage: float = 0.8
    """...and its points must fill this share of its extent (in 5 cm bins); lower accepts
    walls seen through gaps, and objects standing in a row as a wall."""
    merge_max_area_ratio: float = 0.0
    """A region at most this share of the size of a neighbour that surrounds it (and has its
    colour) is a fragment of it and merged into it.  0 (the default) never merges; 0.25
    halves false positives on generated scenes (pieces of dark, hole-riddled objects) for
    ~0.5 ms a frame at 640x480; higher also merges small objects into big neighbours of
    their colour."""
    merge_min_shared: float = 0.35
    """...surrounded by that neighbour on at least this share of its outline."""
    merge_max_lab: float = 12.0
    """...and within this Lab distance of the neighbour's colour where they meet."""
    backdrop_reuse_frames: int = 15
    """While the support plane is reused (the camera holds still), the last wall decision (a
    wall, or none) is reused for up to this many frames; 0 searches every frame, more saves
    ~1.5 ms a frame longer but notices a newly visible wall later."""
    plane: PlaneSettings = field(default_factory=PlaneSettings)
    """The support-plane search."""
    supports: SupportSettings = field(default_factory=SupportSettings)
    """The search for further supports (a table top above the floor, the floor below it)."""
    objects: ObjectsSettings = field(default_factory=ObjectsSettings)
    """How 3D components are tied to the supports they stand on or hang over."""
    color_path_min_valid: float = 0.05
    """With less than this share of pixels with depth in range, and no object found in depth,
    the frame is segmented by color alone; higher falls back sooner on patchy sensors."""
    color_path_flat_fraction: float = 0.9
    """...and so it is when one plane holds this share of the depth points (a flat scene:
    coins, cards or papers on a table, or a sensor that returns a flat plane); lower also
    segments half-empty tables by color, with the wood grain's false positives."""
    color: ColorPathSettings = field(default_factory=ColorPathSettings)
    """The color-driven watershed of that path."""

    def __post_init__(self) -> None:
        if not 0 <= self.min_depth_m < self.max_depth_m:
            raise ValidationError("min_depth_m/max_depth_m", (self.min_depth_m, self.max_depth_m),
                                  "0 <= min_depth_m < max_depth_m")
        if not 0 < self.min_height_m < self.max_height_m:
            raise ValidationError("min_height_m/max_height_m", (self.min_height_m, self.max_height_m),
                                  "0 < min_height_m < max_height_m")
        if not 0 < self.core_fraction < 1:
            raise ValidationError("core_fraction", self.core_fraction, "0 < f < 1")
        if not 0 <= self.min_area_fraction < self.max_area_fraction <= 1:
            raise ValidationError("min_area_fraction/max_area_fraction",
                                  (self.min_area_fraction, self.max_area_fraction),
                                  "0 <= min < max <= 1")
        if not 0 <= self.backdrop_min_coverage <= 1:
            raise ValidationError("backdrop_min_coverage", self.backdrop_min_coverage, "0 <= f <= 1")
        for name, ok, accepted in (
                ("merge_max_area_ratio", self.merge_max_area_ratio >= 0, "a ratio >= 0 (0: off)"),
                ("merge_min_shared", 0 <= self.merge_min_shared <= 1, "0 <= f <= 1"),
                ("merge_max_lab", self.merge_max_lab >= 0, "a Lab distance >= 0")):
            if not ok:
                raise ValidationError(name, getattr(self, name), accepted)
        for name in ("color_path_min_valid", "color_path_flat_fraction"):
            if not 0 <= getattr(self, name) <= 1:
                raise ValidationError(name, getattr(self, name), "0 <= f <= 1")
        if self.backdrop_reuse_frames < 0:
            raise ValidationError("backdrop_reuse_frames", self.backdrop_reuse_frames, "an integer >= 0")
        if not 0 <= self.min_valid_fraction <= 1:
            raise ValidationError("min_valid_fraction", self.min_valid_fraction, "0 <= f <= 1")
        if self.edge_jump_m <= 0 or self.color_distance <= 0:
            raise ValidationError("edge_jump_m/color_distance", (self.edge_jump_m, self.color_distance),
                                  "both > 0")
        if self.depth_step not in (1, 2, 3, 4):
            raise ValidationError("depth_step", self.depth_step, "1, 2, 3 or 4")
        if self.work_width < 64:
            raise ValidationError("work_width", self.work_width, "an integer >= 64")
