"""Read real RGB-D file formats into float32 metres and build :class:`Frame` objects.

Depth encodings (:class:`DepthFileEncoding`), all returned as float32 metres with NaN for "no reading":

- ``m``: float metres, from ``.npy`` or a 32-bit float TIFF.
- ``mm``: 16-bit unsigned millimetres in PNG/PGM (Kinect, RealSense, Astra, rtabmap, slambook).
- ``tum``: 16-bit unsigned, metres = value / 5000 (TUM RGB-D benchmark).
- ``nyu``: raw Kinect v1 11-bit disparity (NYU Depth v2 raw dumps): metres = 351.3 / (1092.5 - d),
  2047 = no reading.  NYU's PGM files store the samples little-endian although the PGM header
  promises big-endian, so values decoded from a Netpbm file (.pgm/.pnm) are byte-swapped first;
  values from .npy or PNG are taken as they are.  Raw dumps are in the depth camera's view, not
  registered to color: load them with :func:`segmentation.depthcamera.load_unregistered_frame`.
- ``sun``: SUN3D millimetres, each uint16 rotated left by 3 bits: mm = (v >> 3) | (v << 13).

Intrinsics files (:func:`read_intrinsics`): our JSON ``{"fx","fy","cx","cy","width","height",
"distortion"?}``; Open3D's camera JSON (column-major ``intrinsic_matrix``, ``width``, ``height``);
ROS ``camera_info`` YAML and OpenCV/rtabmap YAML (``image_width``, ``image_height``,
``camera_matrix`` as ``data:`` list or ``!!opencv-matrix``, optional ``distortion_coefficients``;
also ``cameraMatrix``/``distortionCoefficients`` as written by iai_kinect2).  YAML is parsed with
OpenCV's ``cv2.FileStorage``, which reads both the ``%YAML:1.0`` dialect and plain ROS YAML.

Color images are returned as (H, W, 3) uint8 BGR; grayscale is expanded and alpha dropped.
EXIF orientation is ignored on purpose: rotating the color image would break its registration
with the depth image.
"""

from __future__ import annotations

import io
import json
import os
from collections.abc import Iterator
from contextlib import contextmanager
from enum import StrEnum
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from segmentation.core.errors import FormatError, ValidationError, describe
from segmentation.frame import DepthUnit, Frame, Intrinsics, depth_to_metres

__all__ = [
    "DepthFileEncoding",
    "PathLike",
    "check_intrinsics_size",
    "format_error",
    "load_frame",
    "read_color",
    "read_depth",
    "read_intrinsics",
]

PathLike = str | os.PathLike[str]
ColorImage = NDArray[np.uint8]
DepthImage = NDArray[np.float32]

KINECT_DISPARITY_INVALID = 2047  # raw Kinect v1 disparity value meaning "no reading" (11-bit max)
KINECT_DISPARITY_NUMERATOR_M = 351.3  # metres = NUMERATOR / (OFFSET - disparity) (NYU toolbox)
KINECT_DISPARITY_OFFSET = 1092.5  # disparity offset in that formula
SUN_ROTATION_BITS = 3  # SUN3D depth is each uint16 rotated left by this many bits
UINT16_BITS = 16  # bit width of the 16-bit depth samples
NETPBM_SUFFIXES = frozenset({".pgm", ".pnm"})  # files whose NYU disparity samples are byte-swapped
NPY_SUFFIX = ".npy"  # numpy array files (read with allow_pickle=False)
JSON_SUFFIXES = frozenset({".json"})  # intrinsics files parsed as JSON
YAML_SUFFIXES = frozenset({".yaml", ".yml"})  # intrinsics files parsed with cv2.FileStorage
CAMERA_MATRIX_SIZE = 9  # number of entries of a 3x3 camera matrix
MATRIX_TOLERANCE = 1e-9  # allowed deviation from 0 / 1 in the fixed entries of K
SUPPORTED_DISTORTION_MODELS = frozenset({"", "plumb_bob", "rational_polynomial"})  # OpenCV order
GRAY_CHANNELS, BGR_CHANNELS, BGRA_CHANNELS = 1, 3, 4  # channel counts read_color accepts

COLOR_ACCEPTED = "an 8-bit PNG, JPEG or PPM/PGM image file"
DEPTH_ACCEPTED = "a 16-bit PNG/PGM depth image, a 32-bit float TIFF, or a .npy array"
INTRINSICS_ACCEPTED = ".json (rgbd-detect or Open3D) or .yaml/.yml (ROS camera_info, OpenCV)"


class DepthFileEncoding(StrEnum):
    """How the samples of a depth file encode distance (see the module docstring).

    Files only: frames on the wire say theirs with ``service.net.wireheader.WireDepthEncoding``;
    :class:`~segmentation.frame.DepthUnit` is the metres per raw unit of a decoded array."""

    M = "m"  # float metres
    MM = "mm"  # uint16 millimetres
    TUM = "tum"  # uint16, metres = value / 5000
    NYU = "nyu"  # raw Kinect v1 disparity, byte-swapped in PGM files, 2047 = invalid
    SUN = "sun"  # uint16 millimetres rotated left by 3 bits


def format_error(source: str, got: object, accepted: str) -> FormatError:
    """A :class:`FormatError` worded like a :class:`ValidationError`: source, got, accepted."""
    return FormatError(f"{source}: got {got}; accepted: {accepted}")


@contextmanager
def _in_file(source: str) -> Iterator[None]:
    """Prefix the field of any ValidationError raised inside with ``source`` (the file)."""
    try:
        yield
    except ValidationError as err:
        raise ValidationError(f"{source}: {err.field}", err.got, err.accepted) from err


def _read_bytes(path: Path, what: str, accepted: str) -> bytes:
    try:
        data = path.read_bytes()
    except FileNotFoundError as err:
        raise format_error(f"{what} {path}", "no such file", accepted) from err
    except IsADirectoryError as err:
        raise format_error(f"{what} {path}", "a directory", accepted) from err
    except OSError as err:
        raise format_error(f"{what} {path}", f"an unreadable file ({err})", accepted) from err
    if not data:
        raise format_error(f"{what} {path}", "an empty file", accepted)
    return data


def _decode_image(path: Path, what: str, accepted: str) -> NDArray[Any]:
    data = _read_bytes(path, what, accepted)
    try:
        img = cv2.imdecode(np.frombuffer(data, dtype=np.uint8), cv2.IMREAD_UNCHANGED)
    except cv2.error as err:
        raise format_error(f"{what} {path}", "a file OpenCV cannot decode", accepted) from err
    if img is None:
        raise format_error(f"{what} {path}", f"{len(data)} bytes that are not an image", accepted)
    return np.asarray(img)


def _dtype_text(arr: NDArray[Any]) -> str:
    return f"{arr.dtype.itemsize * 8}-bit {arr.dtype} samples"


def read_color(path: PathLike) -> ColorImage:
    """Read an 8-bit PNG/JPEG/PPM/PGM color image as (H, W, 3) uint8 BGR."""
    p = Path(path)
    img = _decode_image(p, "color image", COLOR_ACCEPTED)
    if img.dtype != np.uint8:
        raise ValidationError(f"color image {p}", _dtype_text(img), COLOR_ACCEPTED)
    channels = 1 if img.ndim == 2 else int(img.shape[2])
    if channels == GRAY_CHANNELS:
        img = cv2.cvtColor(img.reshape(img.shape[:2]), cv2.COLOR_GRAY2BGR)
    elif channels == BGRA_CHANNELS:
        img = cv2.cvtColor(img, cv2.COLOR_BGRA2BGR)
    elif channels != BGR_CHANNELS:
        raise ValidationError(f"color image {p}", f"{channels} channels", "1, 3 or 4 channels")
    return np.ascontiguousarray(img, dtype=np.uint8)


def _encoding(unit: DepthFileEncoding | DepthUnit | str) -> DepthFileEncoding:
    try:
        return DepthFileEncoding(unit)
    except ValueError as err:
        raise ValidationError(
            "depth unit", repr(unit), "one of " + ", ".join(repr(e.value) for e in DepthFileEncoding)
        ) from err


def _read_raw_depth(path: Path) -> NDArray[Any]:
    if path.suffix.lower() != NPY_SUFFIX:
        return _decode_image(path, "depth file", DEPTH_ACCEPTED)
    data = _read_bytes(path, "depth file", DEPTH_ACCEPTED)
    try:
        arr = np.load(io.BytesIO(data), allow_pickle=False)
    except (ValueError, OSError, EOFError) as err:
        raise format_error(f"depth file {path}", f"not a valid .npy array ({err})",
                           DEPTH_ACCEPTED) from err
    if not isinstance(arr, np.ndarray):
        raise format_error(f"depth file {path}", "an .npz archive", "a single .npy array")
    return arr


def _unrotate_sun(raw: NDArray[np.uint16]) -> NDArray[np.uint16]:
    """Undo SUN3D's 3-bit left rotation of each uint16 sample."""
    v = raw.astype(np.uint16)
    return (v >> np.uint16(SUN_ROTATION_BITS)) | (v << np.uint16(UINT16_BITS - SUN_ROTATION_BITS))


def _kinect_disparity_to_metres(disp: NDArray[np.uint16], source: str) -> DepthImage:
    invalid = disp == KINECT_DISPARITY_INVALID
    too_big = disp > KINECT_DISPARITY_INVALID
    if too_big.any():
        raise ValidationError(
            source, f"{int(too_big.sum())} samples above {KINECT_DISPARITY_INVALID} "
                    f"(max {int(disp.max())})",
            "11-bit raw Kinect disparity (0-2047); is this really NYU raw depth?")
    metres = KINECT_DISPARITY_NUMERATOR_M / (KINECT_DISPARITY_OFFSET - disp.astype(np.float64))
    metres[invalid] = np.nan
    return depth_to_metres(metres.astype(np.float32), DepthUnit.M)  # beyond-range (< 0) -> NaN


def read_depth(path: PathLike, unit: DepthFileEncoding | DepthUnit | str) -> DepthImage:
    """Read a depth file in ``unit`` as (H, W) float32 metres, NaN where there is no reading."""
    enc = _encoding(unit)
    p = Path(path)
    source = f"depth file {p}"
    raw = _read_raw_depth(p)
    if raw.ndim != 2:
        got = f"{raw.shape[2]}-channel image" if raw.ndim == 3 else describe(raw)
        raise ValidationError(source, got, "a single-channel (H, W) depth image")
    if enc is DepthFileEncoding.M:
        if raw.dtype.kind != "f":
            raise ValidationError(
                source, _dtype_text(raw),
                "float metres for unit 'm' (.npy or 32-bit float TIFF); "
                "use unit 'mm' or 'tum' for 16-bit integer depth")
        return depth_to_metres(raw.astype(np.float32), DepthUnit.M)
    if raw.dtype != np.uint16:
        raise ValidationError(source, _dtype_text(raw),
                              f"16-bit unsigned (uint16) samples for depth unit {enc.value!r}")
    if enc is DepthFileEncoding.SUN:
        return depth_to_metres(_unrotate_sun(raw), DepthUnit.MM)
    if enc is DepthFileEncoding.NYU:
        disp = raw.byteswap() if p.suffix.lower() in NETPBM_SUFFIXES else raw
        return _kinect_disparity_to_metres(disp, source)
    return depth_to_metres(raw, DepthUnit(enc.value))


def _resolve_size(source: str, file_size: tuple[int | None, int | None],
                  width: int | None, height: int | None) -> tuple[int, int]:
    fw, fh = file_size
    if fw is None or fh is None:
        if width is None or height is None:
            raise ValidationError(f"{source}: image size", "not stated in the file",
                                  "width= and height= keyword arguments")
        return width, height
    for name, asked, stated in (("width", width, fw), ("height", height, fh)):
        if asked is not None and asked != stated:
            raise ValidationError(
                f"{source}: {name}", f"{asked} requested but the file says {stated}",
                "the file's image size (use Intrinsics.scaled to resize)")
    return fw, fh


def _check_camera_matrix(source: str, k: NDArray[np.float64]) -> None:
    fixed = np.array([k[0, 1], k[1, 0], k[2, 0], k[2, 1], k[2, 2] - 1.0])
    if not np.isfinite(k).all() or np.abs(fixed).max() > MATRIX_TOLERANCE:
        raise ValidationError(f"{source}: camera matrix", k.round(6).tolist(),
                              "[[fx, 0, cx], [0, fy, cy], [0, 0, 1]] (no skew)")


def _numbers(source: str, field: str, value: object) -> list[float]:
    if not isinstance(value, list) or not all(
            isinstance(v, (int, float)) and not isinstance(v, bool) for v in value):
        raise ValidationError(f"{source}: {field}", describe(value), "a list of numbers")
    return [float(v) for v in value]


def _optional_int(source: str, field: str, value: object) -> int | None:
    if value is None:
        return None
    if not isinstance(value, int) or isinstance(value, bool):
        raise ValidationError(f"{source}: {field}", describe(value), "an integer number of pixels")
    return value


def _intrinsics_from_json(p: Path, width: int | None, height: int | None) -> Intrinsics:
    source = f"intrinsics file {p}"
    try:
        data = json.loads(_read_bytes(p, "intrinsics file", INTRINSICS_ACCEPTED))
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise format_error(source, f"invalid JSON ({err})", INTRINSICS_ACCEPTED) from err
    if not isinstance(data, dict):
        raise format_error(source, f"a JSON {type(data).__name__}", "a JSON object")
    if "intrinsic_matrix" not in data and "fx" not in data:
        raise format_error(source, f"keys {sorted(data)}",
                           "rgbd-detect intrinsics (fx, fy, cx, cy, width, height) or Open3D "
                           "(intrinsic_matrix, width, height)")
    size = _resolve_size(source, (_optional_int(source, "width", data.get("width")),
                                  _optional_int(source, "height", data.get("height"))),
                         width, height)
    if "intrinsic_matrix" in data:  # Open3D PinholeCameraIntrinsic, column-major
        values = _numbers(source, "intrinsic_matrix", data["intrinsic_matrix"])
        if len(values) != CAMERA_MATRIX_SIZE:
            raise ValidationError(f"{source}: intrinsic_matrix", f"{len(values)} numbers",
                                  f"{CAMERA_MATRIX_SIZE} numbers (column-major 3x3)")
        k = np.array(values, dtype=np.float64).reshape(3, 3, order="F")
        _check_camera_matrix(source, k)
        with _in_file(source):
            return Intrinsics.from_matrix(k, width=size[0], height=size[1])
    dist = _numbers(source, "distortion", data.get("distortion", []))  # rgbd-detect's own form
    with _in_file(source):
        return Intrinsics.from_dict({**data, "width": size[0], "height": size[1],
                                     "distortion": dist})


def _node_numbers(node: Any, source: str, field: str) -> list[float] | None:
    """The numbers of a YAML matrix node (``data:`` list or ``!!opencv-matrix``); None if absent."""
    if node.empty():
        return None
    if node.isMap() and not node.getNode("dt").empty():  # !!opencv-matrix
        try:
            mat = node.mat()
        except cv2.error as err:
            raise ValidationError(f"{source}: {field}", "a malformed !!opencv-matrix",
                                  "rows, cols, dt and rows*cols data values") from err
        return [float(v) for v in np.asarray(mat, dtype=np.float64).ravel()]
    seq = node.getNode("data") if node.isMap() else node
    if not seq.isSeq() or not all(seq.at(i).isReal() or seq.at(i).isInt()
                                  for i in range(seq.size())):
        raise ValidationError(f"{source}: {field}", "a node without a numeric data list",
                              "a matrix with a 'data: [numbers]' list or an !!opencv-matrix")
    return [float(seq.at(i).real()) for i in range(seq.size())]


def _node_int(node: Any, source: str, field: str) -> int | None:
    if node.empty():
        return None
    if not node.isInt():
        raise ValidationError(f"{source}: {field}", "a non-integer value",
                              "an integer number of pixels")
    return int(node.real())


def _intrinsics_from_yaml(p: Path, width: int | None, height: int | None) -> Intrinsics:
    source = f"intrinsics file {p}"
    try:
        text = _read_bytes(p, "intrinsics file", INTRINSICS_ACCEPTED).decode("utf-8")
        fs = cv2.FileStorage(text, cv2.FILE_STORAGE_READ | cv2.FILE_STORAGE_MEMORY)
    except (UnicodeDecodeError, cv2.error, SystemError) as err:  # cv2 wraps parse errors
        raise format_error(source, "YAML that OpenCV cannot parse", INTRINSICS_ACCEPTED) from err
    try:
        if not fs.isOpened():
            raise format_error(source, "YAML that OpenCV cannot open", INTRINSICS_ACCEPTED)
        k_key = next((k for k in ("camera_matrix", "cameraMatrix") if not fs.getNode(k).empty()),
                     None)
        if k_key is None:
            raise format_error(source, f"keys {list(fs.root().keys())}",
                               "a camera_matrix (ROS, OpenCV) or cameraMatrix (iai_kinect2) entry")
        size = _resolve_size(
            source, (_node_int(fs.getNode("image_width"), source, "image_width"),
                     _node_int(fs.getNode("image_height"), source, "image_height")),
            width, height)
        values = _node_numbers(fs.getNode(k_key), source, k_key) or []
        if len(values) != CAMERA_MATRIX_SIZE:
            raise ValidationError(f"{source}: {k_key}", f"{len(values)} numbers",
                                  f"{CAMERA_MATRIX_SIZE} numbers (row-major 3x3)")
        k = np.array(values, dtype=np.float64).reshape(3, 3)
        _check_camera_matrix(source, k)
        model = fs.getNode("distortion_model")
        model_name = model.string() if not model.empty() else ""
        if model_name not in SUPPORTED_DISTORTION_MODELS:
            raise ValidationError(f"{source}: distortion_model", repr(model_name),
                                  ", ".join(sorted(repr(m) for m in SUPPORTED_DISTORTION_MODELS
                                                   if m)) + " (OpenCV coefficient order)")
        d_key = next((k for k in ("distortion_coefficients", "distortionCoefficients")
                      if not fs.getNode(k).empty()), "distortion_coefficients")
        dist = tuple(_node_numbers(fs.getNode(d_key), source, d_key) or ())
    finally:
        fs.release()
    with _in_file(source):
        return Intrinsics.from_matrix(k, width=size[0], height=size[1], distortion=dist)


def read_intrinsics(path: PathLike, *, width: int | None = None,
                    height: int | None = None) -> Intrinsics:
    """Read camera intrinsics from our JSON, Open3D's camera JSON, or ROS/OpenCV YAML.

    ``width``/``height`` give the image size when the file does not state it (iai_kinect2
    YAML); when the file does state it they must agree with it.
    """
    p = Path(path)
    suffix = p.suffix.lower()
    if suffix in JSON_SUFFIXES:
        return _intrinsics_from_json(p, width, height)
    if suffix in YAML_SUFFIXES:
        return _intrinsics_from_yaml(p, width, height)
    raise format_error(f"intrinsics file {p}", f"suffix {p.suffix!r}", INTRINSICS_ACCEPTED)


def check_intrinsics_size(intr: Intrinsics, color: ColorImage, color_path: PathLike) -> None:
    """ValidationError unless ``intr`` states the size of the color image read from ``color_path``."""
    h, w = color.shape[:2]
    if (intr.width, intr.height) != (w, h):
        raise ValidationError("intrinsics", f"size {intr.width}x{intr.height}",
                              f"the size of {Path(color_path)}: {w}x{h}")


def load_frame(
    color_path: PathLike, depth_path: PathLike, *, unit: DepthFileEncoding | DepthUnit | str,
    intrinsics: Intrinsics | PathLike, timestamp_ns: int = 0, sequence: int = 0,
    source: str = "default", pose: NDArray[np.float64] | None = None,
) -> Frame:
    """Read a registered color + depth pair into a :class:`Frame` (BGR color, depth in metres).

    ``intrinsics`` is an :class:`Intrinsics` or a path for :func:`read_intrinsics`.
    """
    enc = _encoding(unit)  # fail on a bad unit before touching any file
    color = read_color(color_path)
    depth = read_depth(depth_path, enc)
    h, w = color.shape[:2]
    if depth.shape != (h, w):
        raise ValidationError(
            f"depth file {Path(depth_path)}", f"size {depth.shape[1]}x{depth.shape[0]}",
            f"the color image's size {w}x{h} ({Path(color_path)}); depth must be registered "
            "to color")
    if isinstance(intrinsics, Intrinsics):
        intr = intrinsics
    else:
        intr = read_intrinsics(intrinsics, width=w, height=h)
    check_intrinsics_size(intr, color, color_path)
    return Frame(color, depth, intr, timestamp_ns=timestamp_ns, sequence=sequence,
                 source=source, pose=pose)
