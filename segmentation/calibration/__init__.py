"""Camera calibration: board corners, one camera, two cameras, board pose, camera files, plots.

- :mod:`.corners`: :class:`Board` (``9x6`` inner corners, square in metres), image discovery,
  :func:`detect_board` (findChessboardCorners + cornerSubPix, or the SB detector).
- :mod:`.mono`: :func:`calibrate_camera` with per-view errors and outlier views.
- :mod:`.stereo`: :func:`calibrate_stereo` (stereoCalibrate after each camera alone, stereoRectify check).
- :mod:`.pose`: :func:`board_pose` / :func:`pose_from_image`, camera-to-world from a board on the table.
- :mod:`.camera_io`: ROS camera_info / OpenCV YAML writers, the extrinsic JSON file, iai_kinect2 corners.
- :mod:`.plots`: the reprojection-error chart and the undistorted / rectified previews (drawn with cv2).
"""

from segmentation.calibration.camera_io import (
    Extrinsic,
    camera_info_yaml,
    opencv_yaml,
    read_corner_points,
    read_extrinsic,
    write_camera_files,
    write_extrinsic,
)
from segmentation.calibration.corners import (
    Board,
    BoardViews,
    Detector,
    collect_images,
    detect_board,
    find_corners,
    load_gray,
)
from segmentation.calibration.errors import CalibrationError
from segmentation.calibration.mono import (
    CalibrationOptions,
    CameraCalibration,
    calibrate_camera,
    find_outliers,
)
from segmentation.calibration.pose import BoardPose, Origin, board_pose, pose_from_image
from segmentation.calibration.stereo import Rectification, StereoCalibration, StereoOptions, calibrate_stereo

__all__ = [
    "Board",
    "BoardPose",
    "BoardViews",
    "CalibrationError",
    "CalibrationOptions",
    "CameraCalibration",
    "Detector",
    "Extrinsic",
    "Origin",
    "Rectification",
    "StereoCalibration",
    "StereoOptions",
    "board_pose",
    "calibrate_camera",
    "calibrate_stereo",
    "camera_info_yaml",
    "collect_images",
    "detect_board",
    "find_corners",
    "find_outliers",
    "load_gray",
    "opencv_yaml",
    "pose_from_image",
    "read_corner_points",
    "read_extrinsic",
    "write_camera_files",
    "write_extrinsic",
]
