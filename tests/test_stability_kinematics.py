"""Stability of the gantry kinematics (lightslab.calibration, product of exponentials):
joints -> T_ref_cam -> joints, rigidity at any travel, and ``aim`` (the optical axis
passes through the target, or the target is refused as out of reach).
"""

from __future__ import annotations

import numpy as np
import pytest
from _stability import PROPERTY, Worst
from hypothesis import given
from hypothesis import strategies as st

from lightslab.calibration import GantryCalibrationError, GantryGeometry, aim

pytestmark = pytest.mark.stability

SEEDS = st.integers(0, 2**32 - 1)


def tipped(v: list[float], rng: np.random.Generator, deg: float) -> np.ndarray:
    """``v`` turned by up to ``deg`` about a random axis."""
    k = rng.normal(size=3)
    k /= np.linalg.norm(k)
    a = np.deg2rad(rng.uniform(-deg, deg))
    u = np.asarray(v, dtype=np.float64)
    return u * np.cos(a) + np.cross(k, u) * np.sin(a) + k * (k @ u) * (1 - np.cos(a))


def misaligned(seed: int) -> GantryGeometry:
    """A random misaligned head: axes tipped up to 2 degrees, pan/tilt lines up to 20 mm
    off the centre of projection, linear scales within 1 %."""
    rng = np.random.default_rng(seed)
    return GantryGeometry(
        x_axis=tipped([1.0, 0, 0], rng, 2) * rng.uniform(0.99, 1.01),
        y_axis=tipped([0, -1.0, 0], rng, 2) * rng.uniform(0.99, 1.01),
        pan_dir=tipped([0, -1.0, 0], rng, 2),
        pan_point_mm=rng.uniform(-20, 20, 3),
        tilt_dir=tipped([1.0, 0, 0], rng, 2),
        tilt_point_mm=rng.uniform(-20, 20, 3),
        turntable_dir=tipped([0, -1.0, 0], rng, 2),
        turntable_point_mm=np.array([0.0, 0.0, 500.0]) + rng.uniform(-5, 5, 3),
    )


def angle_about(axis: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    """Signed angle turning ``a`` into ``b`` about ``axis`` (both projected off it)."""
    a = a - (a @ axis) * axis
    b = b - (b @ axis) * axis
    return float(np.arctan2(axis @ np.cross(a, b), a @ b))


def joints_of(geom: GantryGeometry, T: np.ndarray) -> np.ndarray:
    """Closed-form inverse of the documented model ``Trans(x x_axis + y y_axis) @
    Rot(pan) @ Rot(tilt)``: ``R q = Rot(pan) q`` for the tilt direction ``q`` gives pan,
    the rest of ``R`` gives tilt, and the translation left is linear in x, y."""
    p, q = geom.pan_dir, geom.tilt_dir
    R = T[:3, :3]
    pan = angle_about(p, q, R @ q)
    R_pan = geom.T_ref_cam(np.array([[0.0, 0.0, pan, 0.0, 0.0]]))[0]
    R_tilt = R_pan[:3, :3].T @ R
    r = np.cross(q, [1.0, 0.0, 0.0] if abs(q[0]) < 0.9 else [0.0, 1.0, 0.0])
    tilt = angle_about(q, r, R_tilt @ r)
    rot = geom.T_ref_cam(np.array([[0.0, 0.0, pan, tilt, 0.0]]))[0]
    A = np.column_stack([geom.x_axis, geom.y_axis])
    xy, *_ = np.linalg.lstsq(A, T[:3, 3] - rot[:3, 3], rcond=None)
    return np.array([xy[0], xy[1], pan, tilt])


def test_joints_pose_joints_round_trip_within_1e_9_relative(record_error) -> None:
    """Bound: joints -> T_ref_cam -> joints within 1e-9 relative (mm and rad, relative to
    max(1, |joint|)) for random misaligned heads, travel up to 1e6 mm, pan +-1.5 rad,
    tilt +-1.2 rad; every pose a rigid motion within 1e-12 (R^T R = I, det R = 1)."""
    worst, worst_rigid = Worst(), Worst()

    @PROPERTY
    @given(seed=SEEDS, e=st.integers(-6, 6), pan=st.floats(-1.5, 1.5),
           tilt=st.floats(-1.2, 1.2))
    def prop(seed: int, e: int, pan: float, tilt: float) -> None:
        geom = misaligned(seed)
        rng = np.random.default_rng(seed)
        x, y = rng.uniform(-1, 1, 2) * 10.0**e
        T = geom.T_ref_cam(np.array([[x, y, pan, tilt, 0.0]]))[0]
        R = T[:3, :3]
        worst_rigid.observe(np.abs(R.T @ R - np.eye(3)))
        worst_rigid.observe(abs(np.linalg.det(R) - 1))
        assert worst_rigid.value <= 1e-12
        want = np.array([x, y, pan, tilt])
        got = joints_of(geom, T)
        assert worst.observe(np.abs(got - want) / np.maximum(1.0, np.abs(want))) <= 1e-9

    with record_error.measure("joints -> T_ref_cam -> joints (relative)", 1e-9, worst):
        prop()
    record_error("T_ref_cam rigidity", worst_rigid.value, 1e-12)


def test_gantry_frame_is_rigid_within_1e_12(record_error) -> None:
    """Bound: the gantry frame of any misaligned head is a rotation within 1e-12, with
    x along the x axis and z facing the home camera's side."""
    worst = Worst()

    @PROPERTY
    @given(seed=SEEDS)
    def prop(seed: int) -> None:
        geom = misaligned(seed)
        G = geom.T_gantry_ref[:3, :3]
        worst.observe(np.abs(G @ G.T - np.eye(3)))
        worst.observe(abs(np.linalg.det(G) - 1))
        assert worst.value <= 1e-12
        assert G[0] @ geom.x_axis > 0 and G[2, 2] > 0

    with record_error.measure("gantry frame rigidity", 1e-12, worst):
        prop()


def test_aim_puts_the_target_on_the_optical_axis_within_1e_6_rad(record_error) -> None:
    """Bound: after ``aim`` from any carriage position, targets 300 mm .. 10 km ahead within
    45 degrees: the optical axis points at the target within 1e-6 rad (and forwards)."""
    worst = Worst()

    @PROPERTY
    @given(seed=SEEDS, e=st.floats(2.5, 7.0))
    def prop(seed: int, e: float) -> None:
        geom = misaligned(seed)
        rng = np.random.default_rng(seed)
        x, y = rng.uniform(-500, 500), rng.uniform(-250, 250)
        C0 = geom.T_ref_cam(np.array([[x, y, 0.0, 0.0, 0.0]]))[0][:3, 3]
        ang = np.deg2rad(rng.uniform(0, 45))
        az = rng.uniform(0, 2 * np.pi)
        target = C0 + 10.0**e * np.array(
            [np.sin(ang) * np.cos(az), np.sin(ang) * np.sin(az), np.cos(ang)]
        )
        pan, tilt = aim(geom, x, y, target)
        T = geom.T_ref_cam(np.array([[x, y, pan, tilt, 0.0]]))[0]
        d = target - T[:3, 3]
        d /= np.linalg.norm(d)
        assert T[:3, 2] @ d > 0
        assert worst.observe(np.linalg.norm(np.cross(T[:3, 2], d))) <= 1e-6

    with record_error.measure("aim: angle optical axis to target", 1e-6, worst, "rad"):
        prop()


@pytest.mark.parametrize(
    ("target", "words"),
    [
        ([0.0, 0.0, -500.0], "behind the camera"),  # straight behind: cross product is 0 too
        ([80.0, -30.0, -500.0], "behind the camera"),
        ([5000.0, 0.0, 10.0], "missed by"),  # 89.9 degrees to the side: beyond pan +-1.5
    ],
)
def test_aim_refuses_unreachable_targets(target: list[float], words: str, record_error) -> None:
    """A target the pan/tilt range cannot face is refused (GantryCalibrationError naming
    the target and why), never answered with a pose facing away from it or beside it."""
    with record_error.refused(f"aim at an unreachable target ({words})", GantryCalibrationError,
                              rf"cannot aim at .*{words}"):
        aim(GantryGeometry.nominal(), 0.0, 0.0, np.array(target))
