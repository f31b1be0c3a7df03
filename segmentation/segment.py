"""One entry point for both presets, and a stateful segmenter for video.

``segment(frame)`` is stateless.  ``Segmenter`` keeps the support plane (and the wall
decision) of the previous frame of each source so a video pays for the plane and wall
searches only when the view changes.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any

from segmentation.core.errors import ValidationError
from segmentation.frame import Frame
from segmentation.plane import Plane
from segmentation.regions import Regions
from segmentation.rgbd import Backdrop, RgbdSettings, segment_rgbd
from segmentation.seed import SeedSettings, seed_watershed

__all__ = ["Preset", "SegmentSettings", "Segmenter", "SourcePrior", "segment"]


class Preset(StrEnum):
    """Segmentation presets (``seed``: the original pipeline, as in the ``seed`` architecture
    and tracker mode; never a random seed)."""

    RGBD = "rgbd"  # depth-aware watershed (the default)
    SEED = "seed"  # the original color-only pipeline, for reproducing old runs


@dataclass(frozen=True, slots=True, kw_only=True)
class SegmentSettings:
    """Which preset to run and the settings of each."""

    preset: Preset = Preset.RGBD
    """``rgbd`` works on cluttered tables; ``seed`` reproduces the original pipeline."""
    rgbd: RgbdSettings = field(default_factory=RgbdSettings)
    seed: SeedSettings = field(default_factory=SeedSettings)

    def __post_init__(self) -> None:
        try:
            object.__setattr__(self, "preset", Preset(self.preset))
        except ValueError as err:
            raise ValidationError("preset", repr(self.preset),
                                  "one of " + ", ".join(p.value for p in Preset)) from err


def segment(frame: Frame, *, preset: Preset | str | None = None,
            settings: SegmentSettings | None = None, prior: Plane | None = None,
            debug: dict[str, Any] | None = None) -> Regions:
    """Segment ``frame`` into object regions with ``preset`` (default: the settings' preset).

    With ``debug`` (a dict), the ``rgbd`` preset stores its intermediate stages in it
    (:func:`segmentation.debugviews.stage_pictures` draws them).
    """
    s = settings or SegmentSettings()
    try:
        p = Preset(preset) if preset is not None else s.preset
    except ValueError as err:
        raise ValidationError("preset", repr(preset),
                              "one of " + ", ".join(x.value for x in Preset)) from err
    if p is Preset.SEED:
        return seed_watershed(frame.bgr(), settings=s.seed, valid_depth=frame.valid_depth())
    return segment_rgbd(frame, settings=s.rgbd, prior=prior, debug=debug).regions


@dataclass(frozen=True, slots=True)
class SourcePrior:
    """What :class:`Segmenter` carries from one frame of a source to its next: the support
    plane and the wall decision (a few hundred bytes pickled, so it can travel with a job)."""

    plane: Plane | None
    backdrop: Backdrop | None


class Segmenter:
    """Segments frames of many sources, reusing each source's support plane (and wall decision)
    between frames."""

    def __init__(self, settings: SegmentSettings | None = None) -> None:
        self.settings = settings or SegmentSettings()
        self._planes: dict[str, Plane | None] = {}
        self._backdrops: dict[str, Backdrop | None] = {}
        self.plane_searches = 0
        self.plane_reuses = 0
        self.backdrop_searches = 0

    def plane(self, source: str) -> Plane | None:
        """The last support plane seen for ``source``."""
        return self._planes.get(source)

    def prior(self, source: str) -> SourcePrior | None:
        """What the next frame of ``source`` starts from (None: nothing seen yet)."""
        if source not in self._planes and source not in self._backdrops:
            return None
        return SourcePrior(self._planes.get(source), self._backdrops.get(source))

    def restore(self, source: str, prior: SourcePrior | None) -> None:
        """Make ``prior`` (from :meth:`prior`, here or in another process) what the next frame
        of ``source`` starts from; None forgets it."""
        if prior is None:
            self.reset(source)
        else:
            self._planes[source] = prior.plane
            self._backdrops[source] = prior.backdrop

    def reset(self, source: str | None = None) -> None:
        """Forget the plane and wall of ``source`` (or of every source)."""
        if source is None:
            self._planes.clear()
            self._backdrops.clear()
        else:
            self._planes.pop(source, None)
            self._backdrops.pop(source, None)

    def __call__(self, frame: Frame) -> Regions:
        s = self.settings
        if s.preset is Preset.SEED:
            return segment(frame, settings=s)
        result = segment_rgbd(frame, settings=s.rgbd, prior=self._planes.get(frame.source),
                              prior_backdrop=self._backdrops.get(frame.source))
        if result.plane is not None and result.plane.reused:
            self.plane_reuses += 1
        else:
            self.plane_searches += 1
        if result.backdrop is not None and result.backdrop.age == 0:
            self.backdrop_searches += 1
        self._planes[frame.source] = result.plane
        self._backdrops[frame.source] = result.backdrop
        return result.regions
