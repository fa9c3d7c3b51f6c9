"""Stability of calibration on nearly singular sets: each is either solved within its
stated bound or refused with a typed error that says what to add; and the lens models'
project/unproject round trip across the whole imager.
"""

from __future__ import annotations

import numpy as np
import pytest
from _stability import Worst, few
from hypothesis import given
from hypothesis import strategies as st
from test_calibration_gantry import LENS as GANTRY_LENS
from test_calibration_gantry import SPEC as GANTRY_SPEC
from test_calibration_gantry import observe, true_rig
from test_calibration_intrinsics import SPEC, TRUE

from lightslab.calibration import (
    BoardDetection,
    CalibrationError,
    GantryCalibrationError,
    calibrate_intrinsics,
    look_at_board,
    plan_gantry_poses,
    solve_gantry,
    true_corners,
)

pytestmark = pytest.mark.stability


@pytest.fixture(scope="module")
def plan() -> np.ndarray:
    return plan_gantry_poses(GANTRY_SPEC, GANTRY_LENS, n_poses=40).poses


# eps = 1 mm is left out: that set is refused too, but its solve alone takes ~30 s.
@pytest.mark.parametrize("eps_mm", [50.0, 10.0, 0.1, 0.0])
def test_nearly_collinear_carriage_positions(record_error, plan: np.ndarray,
                                             eps_mm: float) -> None:
    """Bound: carriage positions scattered only eps mm off one line (y = x / 2): either
    refused (GantryCalibrationError naming the x/y axes and what to add) or the camera
    centres over the whole plan within 1.5 mm of the truth (3 sigma of the accepted
    5e-4 per mm over +-500 mm of travel). Before the linear-axis sigma check, eps = 0.1
    was accepted with camera centres 34 mm off."""
    rng = np.random.default_rng(0)
    poses = plan.copy()
    poses[:, 1] = 0.5 * poses[:, 0] + rng.normal(0, eps_mm, len(poses)) * (eps_mm > 0)
    true = true_rig()
    try:
        geom = solve_gantry(observe(true, poses, 0.15), GANTRY_SPEC, GANTRY_LENS)
    except GantryCalibrationError as exc:
        assert ("x_axis" in str(exc) or "y_axis" in str(exc)) and "spread along" in str(exc)
        record_error.was_refused(f"gantry, carriage {eps_mm:g} mm off a line", exc)
        return
    err = np.linalg.norm(geom.T_ref_cam(plan)[:, :3, 3] - true.T_ref_cam(plan)[:, :3, 3], axis=1)
    record_error(f"gantry, carriage {eps_mm:g} mm off a line: camera centres", float(err.max()),
                 1.5, "mm")


def board_set(tilt_deg: float) -> list[BoardDetection]:
    """Six views of the board, each turned by at most ``tilt_deg`` (0: fronto-parallel)."""
    dets = []
    offs = [(-60, -40), (60, -40), (-60, 40), (60, 40), (0, 0), (30, 10)]
    signs = [(1, 0), (-1, 0), (0, 1), (0, -1), (1, 1), (-1, -1)]
    for i, (off, (a, b)) in enumerate(zip(offs, signs, strict=True)):
        T = look_at_board(SPEC, 230.0 + 10 * i, a * tilt_deg, b * tilt_deg, 3.0 * i,
                          offset_mm=off)
        q = true_corners(SPEC, TRUE, T)
        ok = (q[..., 0] > 0) & (q[..., 0] < 639) & (q[..., 1] > 0) & (q[..., 1] < 479)
        g = np.concatenate([q, np.where(ok, 1.0, -1.0)[..., None]], -1)
        dets.append(BoardDetection(f"v{i}.png", g, (640, 480), 0))
    return dets


@pytest.mark.parametrize("tilt_deg", [0.0, 0.5, 3.0, 20.0])
def test_nearly_fronto_parallel_board_sets(record_error, tilt_deg: float) -> None:
    """Bound: board views tilted at most tilt_deg (noise-free corners): refused as
    fronto-parallel (CalibrationError: add views) or the focal length within 0.1 % of the
    truth. (Focal length and distance trade off exactly when nothing is tilted.)"""
    try:
        res = calibrate_intrinsics(board_set(tilt_deg), SPEC, "opencv8", cross_validate=False)
    except CalibrationError as exc:
        assert "fronto-parallel" in str(exc) and "add views" in str(exc)
        assert tilt_deg < 10, "a well-tilted set must not be refused"
        record_error.was_refused(f"intrinsics, views tilted <= {tilt_deg:g} deg", exc)
        return
    rel = np.abs(res.lens.fxy / TRUE.fxy - 1)
    record_error(f"intrinsics, views tilted <= {tilt_deg:g} deg: focal length", float(rel.max()),
                 1e-3)


def test_lens_unproject_project_round_trip_within_1e_6_px(record_error) -> None:
    """Bound: mrcal's iterative unprojection then projection returns every pixel of the
    imager (corners and edges included, OpenCV8 with strong barrel distortion) within
    1e-6 px."""
    worst = Worst()

    @few(20)
    @given(seed=st.integers(0, 2**32 - 1))
    def prop(seed: int) -> None:
        rng = np.random.default_rng(seed)
        q = np.column_stack([rng.uniform(-0.5, 639.5, 200), rng.uniform(-0.5, 479.5, 200)])
        q[:4] = [[-0.5, -0.5], [639.5, -0.5], [639.5, 479.5], [-0.5, 479.5]]
        back = TRUE.project(TRUE.unproject(q))
        assert worst.observe(np.abs(back - q)) <= 1e-6

    with record_error.measure("OpenCV8 unproject -> project", 1e-6, worst, "px"):
        prop()
