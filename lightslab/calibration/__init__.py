"""Calibration layer: ChArUco/AprilTag boards, mrcal lens calibration, gantry geometry and
keystone reprojection of captures onto the slab's st plane (paper section 3.2).

Conventions (every module restates its own): pixel (0, 0) is the centre of the top-left
pixel; camera frames are OpenCV's (x right, y down, z forward); lengths in mm, joint
angles in radians in the API (degrees in files); ``T_a_b`` maps frame-b coordinates to
frame a. ``GantryGeometry.T_ref_cam`` is relative to the home camera: ``ref`` is the camera's
OpenCV frame at the home pose x = y = pan = tilt = 0.
"""

from ._board import DICTIONARIES, BoardError, BoardFile, BoardSpec, load_board, write_board
from ._detect import (
    MIN_CORNERS,
    BoardDetection,
    DetectionError,
    detect_corners,
    detect_images,
    observations_array,
    read_image,
    write_corners_vnl,
)
from ._gantry import (
    POSE_COLUMNS,
    GantryCalibrationError,
    GantryGeometry,
    GantryNominal,
    GantryObservation,
    GantryPlan,
    aim,
    check_pose_spread,
    plan_gantry_poses,
    predict_conditioning,
    rot_line,
    solve_gantry,
)
from ._intrinsics import (
    MODELS,
    CalibrationError,
    IntrinsicsResult,
    board_residuals,
    calibrate_intrinsics,
    imager_grid,
    lensmodel_name,
    plot_intrinsics,
    projection_difference,
    projection_uncertainty_grid,
)
from ._keystone import (
    DEFAULT_EXACT,
    FILTERS,
    KeystoneError,
    KeystoneMap,
    build_keystone_map,
    exact_remap,
    reproject_to_st,
    st_index_to_ray_matrix,
    st_to_pixel_homography,
)
from ._lens import LensError, LensModel, project_masked
from ._lensplan import plan_lens_poses
from ._posefile import CapturePose, PoseFile, load_pose_file
from ._synthetic import (
    T_from_rt,
    calibration_poses,
    look_at_board,
    render_board_view,
    rt_from_T,
    true_corners,
)

__all__ = [
    "DEFAULT_EXACT",
    "DICTIONARIES",
    "FILTERS",
    "MIN_CORNERS",
    "MODELS",
    "POSE_COLUMNS",
    "BoardDetection",
    "BoardError",
    "BoardFile",
    "BoardSpec",
    "CalibrationError",
    "CapturePose",
    "DetectionError",
    "GantryCalibrationError",
    "GantryGeometry",
    "GantryNominal",
    "GantryObservation",
    "GantryPlan",
    "IntrinsicsResult",
    "KeystoneError",
    "KeystoneMap",
    "LensError",
    "LensModel",
    "PoseFile",
    "T_from_rt",
    "aim",
    "board_residuals",
    "build_keystone_map",
    "calibrate_intrinsics",
    "calibration_poses",
    "check_pose_spread",
    "detect_corners",
    "detect_images",
    "exact_remap",
    "imager_grid",
    "lensmodel_name",
    "load_board",
    "load_pose_file",
    "look_at_board",
    "observations_array",
    "plan_gantry_poses",
    "plan_lens_poses",
    "plot_intrinsics",
    "predict_conditioning",
    "project_masked",
    "projection_difference",
    "projection_uncertainty_grid",
    "read_image",
    "render_board_view",
    "reproject_to_st",
    "rot_line",
    "rt_from_T",
    "solve_gantry",
    "st_index_to_ray_matrix",
    "st_to_pixel_homography",
    "true_corners",
    "write_board",
    "write_corners_vnl",
]
