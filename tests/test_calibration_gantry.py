"""Gantry geometry: joint solve against a known misaligned rig, refusals, planner, CLI."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml
from scipy.spatial.transform import Rotation
from typer.testing import CliRunner

from lightslab.calibration import (
    BoardSpec,
    GantryCalibrationError,
    GantryGeometry,
    GantryObservation,
    LensModel,
    plan_gantry_poses,
    render_board_view,
    solve_gantry,
    write_board,
)
from lightslab.cli import app

SPEC = BoardSpec(squares=(14, 10), square_mm=20.0, marker_mm=14.0, px_per_mm=4.0)
LENS = LensModel.opencv8(
    np.array([[700.0, 0, 319.3], [0, 702.0, 241.2], [0, 0, 1]]),
    [-0.1, 0.05, 0, 0, 0, 0, 0, 0],
    640,
    480,
)


def tilted(v: list[float], deg: float, about: list[float]) -> np.ndarray:
    return Rotation.from_rotvec(np.deg2rad(deg) * np.asarray(about, float)).apply(
        np.asarray(v, float)
    )


def true_rig() -> GantryGeometry:
    """5 mm pan/tilt offsets from the centre of projection, 0.5 degree axis tilts, 0.2 %
    scale errors, a skewed y axis and a tilted turntable."""
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec([0.02, -0.03, 0.01]).as_matrix()
    T[:3, 3] = [-140.0, -100.0, 505.0]
    return GantryGeometry(
        x_axis=tilted([1.002, 0, 0], 0.3, [0, 0, 1]),
        y_axis=np.array([0.001, -0.998, 0.002]),
        pan_dir=tilted([0, -1.0, 0], 0.5, [1, 0, 0]),
        pan_point_mm=np.array([5.0, 0.0, -5.0]),
        tilt_dir=tilted([1.0, 0, 0], 0.5, [0, 1, 0]),
        tilt_point_mm=np.array([0.0, 5.0, 3.0]),
        turntable_dir=tilted([0, -1.0, 0], 0.7, [0, 0, 1]),
        turntable_point_mm=np.array([3.0, 0.0, 505.0]),
        T_ref_board0=T,
    )


def observe(
    geom: GantryGeometry, poses: np.ndarray, noise_px: float, seed: int = 0
) -> list[GantryObservation]:
    rng = np.random.default_rng(seed)
    P = SPEC.corner_points_mm().reshape(-1, 3)
    ny, nx = SPEC.corners_shape
    out = []
    for pose in poses:
        T = geom.T_cam_board(pose[None])[0]
        q = LENS.project(P @ T[:3, :3].T + T[:3, 3]).reshape(ny, nx, 2) + rng.normal(
            0, noise_px, (ny, nx, 2)
        )
        ok = (q[..., 0] > 0) & (q[..., 0] < 639) & (q[..., 1] > 0) & (q[..., 1] < 479)
        out.append(
            GantryObservation(pose, np.concatenate([q, np.where(ok, 1.0, -1.0)[..., None]], -1))
        )
    return out


def line_errors(est: GantryGeometry, ref: GantryGeometry, name: str) -> tuple[float, float]:
    """(angle deg, distance mm at the centre of projection's foot) between two axis lines."""
    d, dt = getattr(est, f"{name}_dir"), getattr(ref, f"{name}_dir")
    p, pt = getattr(est, f"{name}_point_mm"), getattr(ref, f"{name}_point_mm")
    ang = float(np.degrees(np.arccos(min(1.0, abs(d @ dt)))))
    foot = pt - (pt @ dt) * dt
    off = (foot - p) - ((foot - p) @ d) * d
    return ang, float(np.linalg.norm(off))


@pytest.fixture(scope="module")
def plan_poses() -> np.ndarray:
    return plan_gantry_poses(SPEC, LENS, n_poses=40).poses


def test_recovers_misaligned_rig(plan_poses: np.ndarray, tmp_path: Path) -> None:
    true = true_rig()
    geom = solve_gantry(observe(true, plan_poses, 0.15), SPEC, LENS)
    for name in ("pan", "tilt", "turntable"):
        ang, dist = line_errors(geom, true, name)
        assert ang < 0.05 and dist < 0.5, (name, ang, dist)
    rep, rep_true = geom.report(), true.report()
    for k in ("pan_offset_mm", "tilt_offset_mm"):
        assert abs(rep[k] - rep_true[k]) < 0.5
    for k in ("x_scale", "y_scale"):
        assert abs(rep[k] - rep_true[k]) < 1e-4
    assert 0.1 < geom.rms_px < 0.2
    # camera poses through the whole travel agree to well under a millimetre
    dT = geom.T_ref_cam(plan_poses)[:, :3, 3] - true.T_ref_cam(plan_poses)[:, :3, 3]
    assert np.abs(dT).max() < 0.5
    # gantry.yaml round trip
    back = GantryGeometry.load(geom.save(tmp_path / "gantry.yaml"))
    np.testing.assert_allclose(back.T_ref_cam(plan_poses), geom.T_ref_cam(plan_poses), atol=1e-9)
    G = geom.T_gantry_ref
    np.testing.assert_allclose(G[:3, :3] @ G[:3, :3].T, np.eye(3), atol=1e-12)
    assert G[0] @ np.append(geom.x_axis, 0) > 0 and G[2, 2] > 0


@pytest.mark.stability
def test_refuses_rotation_about_one_axis_only(plan_poses: np.ndarray, record_error) -> None:
    """Bound: a pose set whose tilt never moves is refused, saying to add tilt rotations."""
    poses = plan_poses.copy()
    poses[:, 3] = 0.0  # tilt never moves
    with record_error.refused("gantry poses with tilt fixed", GantryCalibrationError,
                              r"tilt varies by only .*add tilt rotations"):
        solve_gantry(observe(true_rig(), poses, 0.15), SPEC, LENS)


@pytest.mark.stability
def test_refuses_motions_too_small(plan_poses: np.ndarray, record_error) -> None:
    """Bound: 50 mm of x travel is refused, saying to spread the poses along x."""
    poses = plan_poses.copy()
    poses[:, 0] *= 0.05  # x travel of 50 mm only
    with record_error.refused("gantry poses over 50 mm of x", GantryCalibrationError,
                              r"x varies by only .*spread along x"):
        solve_gantry(observe(true_rig(), poses, 0.15), SPEC, LENS)


@pytest.mark.stability
def test_refuses_poorly_determined_geometry(plan_poses: np.ndarray, record_error) -> None:
    """Very noisy corners (5 px): the solve runs but the pan/tilt lines are not pinned
    down to the required 0.5 mm / 0.05 deg, so it is refused with what to add."""
    with record_error.refused("gantry corners with 5 px noise", GantryCalibrationError,
                              r"poorly determined.*add (pan|tilt) rot"):
        solve_gantry(observe(true_rig(), plan_poses, 5.0), SPEC, LENS)


def test_turntable_optional(plan_poses: np.ndarray) -> None:
    poses = plan_poses.copy()
    poses[:, 4] = 0.0
    geom = solve_gantry(observe(true_rig(), poses, 0.15), SPEC, LENS)
    assert any("turntable axis not calibrated" in n for n in geom.notes)
    ang, dist = line_errors(geom, true_rig(), "pan")
    assert ang < 0.05 and dist < 0.5


def test_planner_is_well_conditioned(plan_poses: np.ndarray) -> None:
    plan = plan_gantry_poses(SPEC, LENS, n_poses=30, seed=2)
    assert plan.poses.shape == (30, 5)
    assert np.ptp(plan.poses[:, 0]) > 800 and np.ptp(plan.poses[:, 1]) > 400
    assert np.ptp(plan.poses[:, 2]) > np.deg2rad(20) and np.ptp(plan.poses[:, 3]) > np.deg2rad(10)
    assert (
        plan.predicted_sigma["pan_point_mm"] < 0.1 and plan.predicted_sigma["tilt_dir_deg"] < 0.01
    )
    assert plan.smallest_relative_sv > 1e-3


def test_cli_gantry_from_images(tmp_path: Path) -> None:
    """End to end: rendered captures at planned poses -> detection -> solve -> yaml."""
    true = true_rig()
    poses = plan_gantry_poses(SPEC, LENS, n_poses=18, seed=5).poses
    _, yml = write_board(SPEC, tmp_path / "board.png")
    cam = tmp_path / "cam.cameramodel"
    LENS.to_cameramodel().write(str(cam))
    caps = []
    for i, pose in enumerate(poses):
        img = render_board_view(
            SPEC, LENS, true.T_cam_board(pose[None])[0], supersample=2, noise_sigma=1.0
        )
        name = f"g{i:02d}.png"
        cv2.imwrite(str(tmp_path / name), img)
        caps.append(
            {
                "image": name,
                "x_mm": float(pose[0]),
                "y_mm": float(pose[1]),
                "pan_deg": float(np.degrees(pose[2])),
                "tilt_deg": float(np.degrees(pose[3])),
                "turntable_deg": float(np.degrees(pose[4])),
            }
        )
    obs = tmp_path / "obs.yaml"
    obs.write_text(yaml.safe_dump({"captures": caps}))
    out = tmp_path / "gantry.yaml"
    r = CliRunner().invoke(
        app,
        [
            "calibrate",
            "gantry",
            str(obs),
            "--board",
            str(yml),
            "--camera",
            str(cam),
            "--out",
            str(out),
        ],
    )
    assert r.exit_code == 0, r.output
    geom = GantryGeometry.load(out)
    for name in ("pan", "tilt"):
        ang, dist = line_errors(geom, true, name)
        assert ang < 0.05 and dist < 0.5, (name, ang, dist)
    # bad observation file: one clear line
    (tmp_path / "bad.yaml").write_text("captures: [{image: g00.png, x_mm: 0}]\n")
    r = CliRunner().invoke(
        app,
        [
            "calibrate",
            "gantry",
            str(tmp_path / "bad.yaml"),
            "--board",
            str(yml),
            "--camera",
            str(cam),
        ],
    )
    out = " ".join(r.output.split())
    assert r.exit_code == 2 and "bad.yaml:1:12: captures.0.y_mm: Field required" in out, out
    assert "Traceback" not in r.output


def test_cli_plan_writes_pose_list(tmp_path: Path) -> None:
    _, yml = write_board(SPEC, tmp_path / "board.png")
    cam = tmp_path / "cam.cameramodel"
    LENS.to_cameramodel().write(str(cam))
    out = tmp_path / "poses.yaml"
    r = CliRunner().invoke(
        app,
        [
            "calibrate",
            "plan",
            "--board",
            str(yml),
            "--camera",
            str(cam),
            "--out",
            str(out),
            "--n-poses",
            "24",
        ],
    )
    assert r.exit_code == 0, r.output
    d = yaml.safe_load(out.read_text())
    assert len(d["captures"]) == 24
    assert {"image", "x_mm", "y_mm", "pan_deg", "tilt_deg", "turntable_deg"} <= set(
        d["captures"][0]
    )
    assert d["predicted_sigma"]["pan_point_mm"] < 0.2


def test_gantry_file_refused_at_its_line(tmp_path: Path) -> None:
    """A hand-edited gantry.yaml is read through the YAML loader: a typo'd key and a zero
    axis are refused at file:line with the field, and a saved file round-trips."""
    g = GantryGeometry.nominal()
    p = g.save(tmp_path / "gantry.yaml")
    back = GantryGeometry.load(p)
    np.testing.assert_allclose(back.x_axis, g.x_axis)
    np.testing.assert_allclose(back.turntable_point_mm, g.turntable_point_mm)
    text = p.read_text()
    (tmp_path / "typo.yaml").write_text(text.replace("tilt_axis:", "tilt_axes:"))
    with pytest.raises(GantryCalibrationError, match=r"typo\.yaml:\d+:\d+: tilt_axes"):
        GantryGeometry.load(tmp_path / "typo.yaml")
    bad = text.replace("pan_axis:\n  direction:\n  - 0.0\n  - -1.0\n  - 0.0",
                       "pan_axis:\n  direction:\n  - 0.0\n  - 0.0\n  - 0.0")
    assert bad != text
    (tmp_path / "zero.yaml").write_text(bad)
    with pytest.raises(GantryCalibrationError, match=r"zero\.yaml:\d+:\d+: pan_axis\.direction"):
        GantryGeometry.load(tmp_path / "zero.yaml")
    with pytest.raises(GantryCalibrationError, match="no such gantry file"):
        GantryGeometry.load(tmp_path / "missing.yaml")
