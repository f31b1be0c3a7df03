"""Deterministic synthetic tabletop RGB-D sequences with ground truth.

``generate_scene(config, seed=...)`` gives one :class:`~segmentation.frame.Frame` and its
:class:`GroundTruth`; ``generate_sequence`` gives ``config.n_frames`` of them from a static
camera with some objects moving.  Fruits are the shipped labeled photos (see
:data:`PHOTO_ROOT`) drawn as camera-facing relief sprites whose depth follows the silhouette
(an ellipsoid stands in for them in the layout); boxes and cans are ray-cast primitives.
"""

from segmentation.synthetic.config import FruitTexture, PhotoSplit, SceneConfig
from segmentation.synthetic.layout import ObjectKind
from segmentation.synthetic.photos import PHOTO_ROOT, Photo, cut_silhouette, load_photos
from segmentation.synthetic.preview import colorize_depth, dump_preview, overlay_labels
from segmentation.synthetic.sequence import SOURCE, generate_scene, generate_sequence
from segmentation.synthetic.truth import GroundTruth

__all__ = [
    "PHOTO_ROOT",
    "SOURCE",
    "FruitTexture",
    "GroundTruth",
    "ObjectKind",
    "Photo",
    "PhotoSplit",
    "SceneConfig",
    "colorize_depth",
    "cut_silhouette",
    "dump_preview",
    "generate_scene",
    "generate_sequence",
    "load_photos",
    "overlay_labels",
]
