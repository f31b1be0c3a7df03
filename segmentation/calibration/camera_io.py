"""Camera files: ROS camera_info YAML, OpenCV YAML, extrinsic JSON, iai_kinect2 corner files.

- :func:`camera_info_yaml` / :func:`write_camera_files`: the ``camera_info`` YAML that ROS's
  camera_calibration writes (``image_width``, ``image_height``, ``camera_name``,
  ``camera_matrix: {rows, cols, data}``, ``distortion_model``, ``distortion_coefficients``,
  ``rectification_matrix``, ``projection_matrix``) and, beside it (``NAME.opencv.yaml``), an
  OpenCV ``cv2.FileStorage`` YAML in the layout of OpenCV's calibration sample.  Both are read
  back by :func:`segmentation.loaders.read_intrinsics`.
- :class:`Extrinsic`, :func:`write_extrinsic`, :func:`read_extrinsic`: a rigid 4x4 transform in a
  small JSON file under one key ``SOURCE_to_TARGET`` (``p_target = M @ p_source``, metres), e.g.
  ``left_to_right``, ``color_to_ir`` or ``camera_to_world`` (the tracker's extrinsic file reads
  that key directly).  Other keys are metadata.  TOML files with the same layout are read too.
- :func:`read_corner_points`: an iai_kinect2 ``*_points.yaml`` file (a flat x, y list).
"""

from __future__ import annotations

import json
import re
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from segmentation.calibration.errors import CalibrationError
from segmentation.calibration.mono import CameraCalibration
from segmentation.core.errors import FormatError, ValidationError
from segmentation.core.settings import atomic_write_text

__all__ = [
    "Extrinsic",
    "camera_info_yaml",
    "opencv_yaml",
    "read_corner_points",
    "read_extrinsic",
    "write_camera_files",
    "write_extrinsic",
]

PLUMB_BOB_COEFFICIENTS = 5  # ROS plumb_bob: k1 k2 p1 p2 k3
RATIONAL_COEFFICIENTS = 8  # ROS rational_polynomial: k1 k2 p1 p2 k3 k4 k5 k6
OPENCV_SUFFIX = ".opencv.yaml"  # the OpenCV YAML is written beside the ROS one under this suffix
MATRIX_SIZE = 4
RIGID_TOLERANCE = 1e-6  # largest deviation of R^T R from I (and det R from 1) of a written/read pose
FRAME_RE = re.compile(r"^[A-Za-z][A-Za-z0-9]*$")  # frame names: letters and digits (no "_to_" clash)
_ROW_RE = re.compile(r"\[\s+([-+0-9.eE,\s]+?)\s+\]")  # a JSON list of numbers, to print on one line
KEY_RE = re.compile(r"^([A-Za-z][A-Za-z0-9]*)_to_([A-Za-z][A-Za-z0-9]*)$")
EXTRINSIC_ACCEPTED = ("a JSON (or TOML) object with one SOURCE_to_TARGET key holding a 4x4 rigid "
                      "matrix, e.g. {\"camera_to_world\": [[r00, r01, r02, tx], ..., [0, 0, 0, 1]]}")


def _distortion_model(n: int) -> str:
    if n == PLUMB_BOB_COEFFICIENTS:
        return "plumb_bob"
    if n == RATIONAL_COEFFICIENTS:
        return "rational_polynomial"
    raise ValidationError("distortion", f"{n} coefficients",
                          f"{PLUMB_BOB_COEFFICIENTS} (plumb_bob) or {RATIONAL_COEFFICIENTS} "
                          "(rational_polynomial)")


def _yaml_number(v: float) -> str:
    """Shortest round-trip text with a '.' in the mantissa (PyYAML reads ``1e-05`` as a string)."""
    text = repr(float(v))
    mantissa, e, exponent = text.partition("e")
    return f"{mantissa}.0e{exponent}" if e and "." not in mantissa else text


def _yaml_matrix(name: str, m: NDArray[Any]) -> str:
    a = np.atleast_2d(np.asarray(m, dtype=np.float64))
    data = ", ".join(_yaml_number(v) for v in a.ravel())
    return f"{name}:\n  rows: {a.shape[0]}\n  cols: {a.shape[1]}\n  data: [{data}]\n"


def _new_camera_matrix(calib: CameraCalibration) -> NDArray[np.float64]:
    k, _ = cv2.getOptimalNewCameraMatrix(np.array(calib.camera_matrix), np.array(calib.distortion),
                                         calib.image_size, 0.0)
    return np.asarray(k, dtype=np.float64)


def camera_info_yaml(calib: CameraCalibration, *, camera_name: str = "camera",
                     rectification: NDArray[Any] | None = None,
                     projection: NDArray[Any] | None = None) -> str:
    """The ROS camera_info YAML text of ``calib``.

    For one camera (as ROS's calibrator) R is identity and P = [K' 0] with K' the undistorted
    image's camera matrix (``getOptimalNewCameraMatrix``, alpha 0); a stereo pair passes its
    rectification R and projection P.
    """
    if not camera_name or any(c in camera_name for c in ":\n#\"'"):
        raise ValidationError("camera_name", repr(camera_name),
                              "a non-empty name without : # quotes or newlines")
    w, h = calib.image_size
    r = np.eye(3) if rectification is None else np.asarray(rectification, dtype=np.float64)
    if projection is None:
        p = np.zeros((3, 4))
        p[:, :3] = _new_camera_matrix(calib)
    else:
        p = np.asarray(projection, dtype=np.float64)
    return (f"image_width: {w}\nimage_height: {h}\ncamera_name: {camera_name}\n"
            + _yaml_matrix("camera_matrix", calib.camera_matrix)
            + f"distortion_model: {_distortion_model(calib.distortion.size)}\n"
            + _yaml_matrix("distortion_coefficients", calib.distortion.reshape(1, -1))
            + _yaml_matrix("rectification_matrix", r) + _yaml_matrix("projection_matrix", p))


def opencv_yaml(calib: CameraCalibration, *, camera_name: str = "camera") -> str:
    """The OpenCV FileStorage YAML text (the layout of OpenCV's calibration sample output)."""
    fs = cv2.FileStorage("out.yaml", cv2.FILE_STORAGE_WRITE | cv2.FILE_STORAGE_MEMORY)
    fs.write("camera_name", camera_name)
    fs.write("nframes", len(calib.names))
    fs.write("image_width", calib.image_size[0])
    fs.write("image_height", calib.image_size[1])
    fs.write("board_width", calib.board.cols)
    fs.write("board_height", calib.board.rows)
    fs.write("square_size", calib.board.square_m)
    fs.write("flags", calib.flags)
    fs.write("camera_matrix", np.array(calib.camera_matrix))
    fs.write("distortion_model", _distortion_model(calib.distortion.size))
    fs.write("distortion_coefficients", np.array(calib.distortion).reshape(1, -1))
    fs.write("avg_reprojection_error", calib.rms_px)
    fs.write("per_view_reprojection_errors", np.array(calib.per_view_rms_px).reshape(-1, 1))
    return str(fs.releaseAndGetString())


def opencv_path(ros_path: str | Path) -> Path:
    """Where the OpenCV YAML goes beside the ROS one: ``camera.yaml`` -> ``camera.opencv.yaml``."""
    p = Path(ros_path)
    return p.with_name(p.name.removesuffix(p.suffix) + OPENCV_SUFFIX)


def write_camera_files(path: str | Path, calib: CameraCalibration, *, camera_name: str = "camera",
                       rectification: NDArray[Any] | None = None,
                       projection: NDArray[Any] | None = None) -> tuple[Path, Path]:
    """Write the ROS camera_info YAML at ``path`` and the OpenCV YAML beside it; both paths."""
    p = Path(path)
    if p.suffix.lower() not in (".yaml", ".yml"):
        raise ValidationError("camera file", str(p), "a .yaml or .yml path (ROS camera_info)")
    atomic_write_text(p, camera_info_yaml(calib, camera_name=camera_name, rectification=rectification,
                                          projection=projection))
    cv_path = opencv_path(p)
    atomic_write_text(cv_path, opencv_yaml(calib, camera_name=camera_name))
    return p, cv_path


def _check_rigid(where: str, m: NDArray[np.float64]) -> None:
    r = m[:3, :3]
    ok = (np.isfinite(m).all() and np.allclose(m[3], (0.0, 0.0, 0.0, 1.0))
          and float(np.abs(r.T @ r - np.eye(3)).max()) <= RIGID_TOLERANCE
          and abs(float(np.linalg.det(r)) - 1.0) <= RIGID_TOLERANCE)
    if not ok:
        raise ValidationError(where, "a matrix that is not a rigid transform",
                              "a rotation and translation with last row 0 0 0 1")


@dataclass(frozen=True, slots=True, kw_only=True)
class Extrinsic:
    """A rigid transform of ``source`` frame coordinates into ``target``: p_target = matrix @ p_source."""

    source: str
    target: str
    matrix: NDArray[np.float64]
    """(4, 4) rigid transform, metres."""
    metadata: Mapping[str, Any] = field(default_factory=dict)
    """Extra JSON-able facts written with it (RMS, board, images, convention)."""

    def __post_init__(self) -> None:
        for name in ("source", "target"):
            v = getattr(self, name)
            if not isinstance(v, str) or FRAME_RE.match(v) is None:
                raise ValidationError(f"extrinsic.{name}", repr(v), "a frame name of letters and digits "
                                      "starting with a letter (e.g. color, ir, left, camera, world)")
        m = np.array(self.matrix, dtype=np.float64)
        if m.shape != (MATRIX_SIZE, MATRIX_SIZE):
            raise ValidationError("extrinsic.matrix", f"shape {m.shape}", "a 4x4 matrix")
        _check_rigid("extrinsic.matrix", m)
        m.flags.writeable = False
        object.__setattr__(self, "matrix", m)

    @property
    def key(self) -> str:
        return f"{self.source}_to_{self.target}"

    @property
    def rotation(self) -> NDArray[np.float64]:
        return self.matrix[:3, :3]

    @property
    def translation(self) -> NDArray[np.float64]:
        return self.matrix[:3, 3]

    def inverse(self) -> Extrinsic:
        """The transform of ``target`` coordinates into ``source``."""
        inv = np.eye(4)
        inv[:3, :3] = self.rotation.T
        inv[:3, 3] = -self.rotation.T @ self.translation
        meta = {k: v for k, v in self.metadata.items() if k != "convention"}
        return Extrinsic(source=self.target, target=self.source, matrix=inv, metadata=meta)


def write_extrinsic(path: str | Path, extrinsic: Extrinsic) -> Path:
    """Write ``extrinsic`` as JSON: ``{"SOURCE_to_TARGET": [[4 rows]], ...metadata}``."""
    p = Path(path)
    if p.suffix.lower() != ".json":
        raise ValidationError("extrinsic file", str(p), "a .json path")
    meta = {k: v for k, v in extrinsic.metadata.items() if KEY_RE.match(k) is None}
    doc = {extrinsic.key: [[float(v) for v in row] for row in extrinsic.matrix],
           "convention": f"p_{extrinsic.target} = {extrinsic.key} @ p_{extrinsic.source} (metres)", **meta}
    text = _ROW_RE.sub(lambda m: "[" + ", ".join(v.strip() for v in m.group(1).split(",")) + "]",
                       json.dumps(doc, indent=2))
    atomic_write_text(p, text + "\n")
    return p


def _matrix(where: str, value: object) -> NDArray[np.float64]:
    try:
        m = np.array(value, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise FormatError(f"{where}: got a non-numeric value; accepted: {EXTRINSIC_ACCEPTED}") from err
    if m.size == MATRIX_SIZE * MATRIX_SIZE:
        m = m.reshape(MATRIX_SIZE, MATRIX_SIZE)
    if m.shape != (MATRIX_SIZE, MATRIX_SIZE):
        raise FormatError(f"{where}: got shape {m.shape}; accepted: {EXTRINSIC_ACCEPTED}")
    return m


def read_extrinsic(path: str | Path, *, source: str | None = None, target: str | None = None) -> Extrinsic:
    """Read an extrinsic file; with ``source``/``target`` given, the transform between those frames
    (the stored one or its inverse)."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as err:
        raise FormatError(f"extrinsic file {p}: got an unreadable file ({err}); accepted: "
                          f"{EXTRINSIC_ACCEPTED}") from err
    try:
        data: Any = tomllib.loads(text) if p.suffix.lower() == ".toml" else json.loads(text)
    except (json.JSONDecodeError, tomllib.TOMLDecodeError) as err:
        raise FormatError(f"extrinsic file {p}: got invalid {p.suffix.lstrip('.') or 'JSON'} ({err}); "
                          f"accepted: {EXTRINSIC_ACCEPTED}") from err
    found = [(k, m) for k in data if (m := KEY_RE.match(k))] if isinstance(data, dict) else []
    keys = [k for k, _ in found]
    if len(found) != 1:
        got = f"keys {keys}" if keys else "no SOURCE_to_TARGET key"
        raise FormatError(f"extrinsic file {p}: got {got}; accepted: {EXTRINSIC_ACCEPTED}")
    m = found[0][1]
    matrix = _matrix(f"extrinsic file {p}: {keys[0]}", data[keys[0]])
    try:
        ext = Extrinsic(source=m.group(1), target=m.group(2), matrix=matrix,
                        metadata={k: v for k, v in data.items() if k != keys[0]})
    except ValidationError as err:
        raise FormatError(f"extrinsic file {p}: {err}") from err
    want = (source or ext.source, target or ext.target)
    if want == (ext.source, ext.target):
        return ext
    if want == (ext.target, ext.source):
        return ext.inverse()
    raise CalibrationError(f"extrinsic file {p}", f"{ext.key} (frames {ext.source}, {ext.target})",
                           f"a transform between {want[0]} and {want[1]}")


def read_corner_points(path: str | Path) -> NDArray[np.float32]:
    """The (k, 2) corners of an iai_kinect2 ``*_points.yaml`` file (``points: [x0, y0, x1, ...]``)."""
    p = Path(path)
    accepted = "an OpenCV YAML file with 'points' as a flat x, y list (iai_kinect2 *_points.yaml)"
    try:
        fs = cv2.FileStorage(str(p), cv2.FILE_STORAGE_READ)
    except cv2.error as err:
        raise FormatError(f"corner file {p}: got YAML OpenCV cannot parse; accepted: {accepted}") from err
    try:
        node = fs.getNode("points") if fs.isOpened() else None
        if node is None or node.empty() or not node.isSeq() or node.size() % 2:
            raise FormatError(f"corner file {p}: got no even-length 'points' list; accepted: {accepted}")
        values = [node.at(i).real() for i in range(node.size())]
    finally:
        fs.release()
    pts = np.asarray(values, dtype=np.float32).reshape(-1, 2)
    if not np.isfinite(pts).all():
        raise FormatError(f"corner file {p}: got non-finite points; accepted: {accepted}")
    return pts
