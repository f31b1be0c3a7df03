"""The labelled real frames of the real-scene regression suite (tests/data/real_scenes).

Each frame is a real sensor capture copied into tests/data (see each folder's SOURCES.md);
its hand-drawn boxes are in ``tests/data/real_scenes/labels/<name>.json`` (the format and the
labelling rules are in tests/data/real_scenes/README.md).
"""

from __future__ import annotations

import json
from dataclasses import dataclass

import numpy as np

from segmentation.depthcamera import load_unregistered_frame, read_depth_camera
from segmentation.frame import Frame, Intrinsics
from segmentation.loaders import load_frame, read_color, read_intrinsics
from tests.conftest import DATA, DESK_K

LABELS = DATA / "real_scenes" / "labels"

UOIS_K = (612.937, 613.173, 322.549, 248.158)  # uois_tabletop/SOURCES.md (camera_params.json)
PRIMESENSE_K = (525.0, 525.0, 319.5, 239.5)  # Open3D's PrimeSense default, rtabmap's calib
NYU_COLOR_K = (518.858, 519.470, 325.582, 253.736)  # NYU toolbox (open3d_rgbd/nyu_color_intrinsics.json)

#: name -> (color file, depth file, depth unit, (fx, fy, cx, cy)), paths under tests/data
SCENES: dict[str, tuple[str, str, str, tuple[float, float, float, float]]] = {
    "uois_1": ("uois_tabletop/color_1.png", "uois_tabletop/depth_1.png", "mm", UOIS_K),
    "uois_2": ("uois_tabletop/color_2.png", "uois_tabletop/depth_2.png", "mm", UOIS_K),
    "desk_1": ("slambook_rgbd/ch7/1.png", "slambook_rgbd/ch7/1_depth.png", "tum", DESK_K),
    "desk_2": ("slambook_rgbd/ch7/2.png", "slambook_rgbd/ch7/2_depth.png", "tum", DESK_K),
    # a freiburg3 office desk: fr3 intrinsics (Open3D's SOURCES.md)
    "tum_office": ("open3d_rgbd/TUM_color.png", "open3d_rgbd/TUM_depth.png", "tum",
                   (535.4, 539.2, 320.1, 247.6)),
    # raw Kinect depth, registered on loading with the NYU toolbox's calibration (UNREGISTERED)
    "nyu": ("open3d_rgbd/NYU_color.ppm", "open3d_rgbd/NYU_depth.pgm", "nyu", NYU_COLOR_K),
    "rtabmap_17": ("rtabmap_rgbd/rgb/17.jpg", "rtabmap_rgbd/depth/17.png", "mm", PRIMESENSE_K),
    "rtabmap_154": ("rtabmap_rgbd/rgb/154.jpg", "rtabmap_rgbd/depth/154.png", "mm", PRIMESENSE_K),
    # the D435 bag's frame, depth registered to color by service.ros.bag (SOURCES.md there)
    "realsense": ("real_scenes/realsense_registered/color.png",
                  "real_scenes/realsense_registered/depth_mm.png", "mm",
                  (613.2036743164062, 613.4193115234375, 319.9388427734375, 239.18299865722656)),
    # Middlebury 2014 "Motorcycle" (scikit-image's quarter-size copy), depth from its
    # ground-truth disparity: z = f * B / (d + doffs)
    "motorcycle": ("middlebury_motorcycle/color.png", "middlebury_motorcycle/depth_mm.png", "mm",
                   (994.978, 994.978, 311.193, 254.877)),
}


#: frames whose depth is in a separate depth camera's view:
#: name -> (color intrinsics, depth intrinsics, depth_to_color) files under tests/data
UNREGISTERED: dict[str, tuple[str, str, str]] = {
    "nyu": ("open3d_rgbd/nyu_color_intrinsics.json", "open3d_rgbd/nyu_depth_intrinsics.json",
            "open3d_rgbd/nyu_depth_to_color.json"),
}


@dataclass(frozen=True)
class LabeledObject:
    """One hand-drawn box; ``optional`` objects count neither as misses nor as false positives."""

    name: str
    box: tuple[int, int, int, int]
    optional: bool
    probes: tuple[tuple[int, int], ...]
    tall: bool


def load_scene(name: str) -> Frame:
    """The real frame ``name`` of :data:`SCENES` as a :class:`Frame` (depth in metres)."""
    color, depth, unit, (fx, fy, cx, cy) = SCENES[name]
    if name in UNREGISTERED:
        color_k, depth_k, extrinsic = UNREGISTERED[name]
        return load_unregistered_frame(
            DATA / color, DATA / depth, unit=unit, intrinsics=read_intrinsics(DATA / color_k),
            depth_camera=read_depth_camera(DATA / depth_k, DATA / extrinsic), source=name)
    h, w = read_color(DATA / color).shape[:2]
    return load_frame(DATA / color, DATA / depth, unit=unit,
                      intrinsics=Intrinsics(fx, fy, cx, cy, w, h), source=name)


def load_labels(name: str) -> list[LabeledObject]:
    """The labelled objects of frame ``name``."""
    data = json.loads((LABELS / f"{name}.json").read_text())
    out = []
    for o in data["objects"]:
        x, y, w, h = (int(v) for v in o["box"])
        out.append(LabeledObject(str(o["name"]), (x, y, w, h), bool(o.get("optional", False)),
                                 tuple((int(p[0]), int(p[1])) for p in o.get("probes", [])),
                                 bool(o.get("tall", False))))
    return out


def truth_depth(frame: Frame, obj: LabeledObject, *, window: int = 5) -> float:
    """The labelled object's depth (m): the median valid depth around its probe points when it
    has them (objects that do not fill their box: chairs, rings), else of the central half of
    its box."""
    d = np.asarray(frame.depth, np.float64)
    if obj.probes:
        r = window // 2
        vals = np.concatenate([d[max(py - r, 0):py + r + 1, max(px - r, 0):px + r + 1].ravel()
                               for px, py in obj.probes])
    else:
        x, y, bw, bh = obj.box
        vals = d[y + bh // 4:y + bh - bh // 4, x + bw // 4:x + bw - bw // 4].ravel()
    vals = vals[np.isfinite(vals) & (vals > 0)]
    return float(np.median(vals)) if len(vals) else float("nan")
