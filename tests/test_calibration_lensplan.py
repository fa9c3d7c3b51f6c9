"""Planning a lens (intrinsics) set on the gantry before any lens is known, and fitting
the lens from the sim's renders of it."""

from __future__ import annotations

import contextlib
from pathlib import Path

import numpy as np
import pytest

from lightslab.calibration import (
    BoardSpec,
    DetectionError,
    GantryCalibrationError,
    GantryGeometry,
    GantryNominal,
    LensModel,
    calibrate_intrinsics,
    detect_corners,
    plan_lens_poses,
)
from lightslab.simulation import CameraIntrinsics, RigConfig, SimRig, load_rig

REPO = Path(__file__).resolve().parents[1]
SPEC = BoardSpec(squares=(10, 7), square_mm=20.0, marker_mm=14.0)


def test_lens_plan_spreads_the_board_over_the_imager() -> None:
    guess = LensModel.pinhole(650.0, 650.0, 319.5, 239.5, 640, 480)
    nominal = GantryNominal(turntable_point_mm=(0.0, 0.0, 500.0))
    poses = plan_lens_poses(SPEC, guess, n_poses=25, nominal=nominal, seed=3)
    assert poses.shape == (25, 5)
    assert (np.abs(poses[:, 0]) <= 400).all() and (np.abs(poses[:, 1]) <= 200).all()
    geom = GantryGeometry.nominal(nominal)
    w, h = SPEC.size_mm
    geom.T_ref_board0[:3, 3] = np.array([0.0, 0.0, 500.0]) - [w / 2, h / 2, 0.0]
    c = geom.T_cam_board(poses) @ np.array([w / 2, h / 2, 0.0, 1.0])
    q = guess.project(c[:, :3])
    # board centres reach the outer fifths of the imager on both axes and both sides
    assert q[:, 0].min() < 0.2 * 640 and q[:, 0].max() > 0.8 * 640
    assert q[:, 1].min() < 0.2 * 480 and q[:, 1].max() > 0.8 * 480
    assert np.ptp(poses[:, 4]) >= np.radians(40)  # the turntable tilts the board
    with pytest.raises(GantryCalibrationError, match="could only place"):
        plan_lens_poses(BoardSpec(squares=(10, 7), square_mm=80.0, marker_mm=56.0), guess,
                        n_poses=5, nominal=nominal, min_visible=0.99)


def test_lens_fitted_from_a_planned_set_in_the_sim() -> None:
    base = load_rig(REPO / "configs" / "rigs" / "sim.yaml")
    cfg = RigConfig(gantry=base.gantry,
                    camera=CameraIntrinsics(width=640, height=480, fx=700, fy=700, cx=322.0,
                                            cy=236.5))
    sim = SimRig(REPO / "configs" / "scenes" / "board.yaml", cfg)
    try:
        spec = sim.board_spec("board")
        guess = LensModel.pinhole(650.0, 650.0, 319.5, 239.5, 640, 480)  # off by 7 %
        poses = plan_lens_poses(spec, guess, n_poses=24,
                                nominal=GantryNominal(turntable_point_mm=(0.0, 0.0, 500.0)))
        dets = []
        for i, p in enumerate(poses):
            sim.set_joint_positions({"x": p[0], "y": p[1], "pan": p[2],
                                     "tilt": p[3], "turntable": p[4]})
            with contextlib.suppress(DetectionError):
                dets.append(detect_corners(sim.render(), spec, source=f"pose {i}"))
    finally:
        sim.close()
    assert len(dets) >= 20
    res = calibrate_intrinsics(dets, spec, "opencv8", distance_mm=500.0, cross_validate=False)
    fx, fy, cx, cy = res.lens.intrinsics[:4]
    assert abs(fx / 700 - 1) < 0.006 and abs(fy / 700 - 1) < 0.006, (fx, fy)
    assert abs(cx - 322.0) < 3 and abs(cy - 236.5) < 3, (cx, cy)
