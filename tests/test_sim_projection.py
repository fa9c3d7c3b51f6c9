"""The MuJoCo camera matches the OpenCV pinhole model to 0.1 px, everywhere in the image,
with the principal point off centre (the principalpixel sign is pinned here)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import ndimage

from lightslab.lightfield import PinholeCamera, look_at
from lightslab.simulation import (
    CameraIntrinsics,
    GantryConfig,
    ObjectConfig,
    RigConfig,
    SceneConfig,
    SimRig,
    principal_pixel,
)


def project(cam: PinholeCamera, P_world: np.ndarray) -> np.ndarray:
    T = np.linalg.inv(cam.T_world_cam)
    pc = P_world @ T[:3, :3].T + T[:3, 3]
    return np.stack([cam.fx * pc[:, 0] / pc[:, 2] + cam.cx,
                     cam.fy * pc[:, 1] / pc[:, 2] + cam.cy], axis=-1)


def marker_scene(points_mm: np.ndarray, radius_mm: float, facing: np.ndarray) -> SceneConfig:
    """Self-lit white discs on black, parallel to the image plane (normal ``facing``), so
    each images as a circle centred on its centre's projection (a sphere's image is an
    ellipse pushed outwards, by ~0.05 px here)."""
    objs = [ObjectConfig(kind="cylinder", pos_mm=tuple(p), size_mm=(radius_mm, 0.01),
                         zaxis=tuple(facing), rgba=(1, 1, 1, 1), emission=1.0, specular=0.0,
                         on_turntable=False) for p in points_mm]
    return SceneConfig(name="markers", objects=objs, lights=[], surround=False,
                       platter_z_mm=None, ambient=0.0)


def centroids(img: np.ndarray, n: int) -> np.ndarray:
    """Intensity-weighted centroids (x, y) of the n blobs, sorted to match by nearest."""
    g = img.astype(np.float64).mean(axis=-1)
    labels, k = ndimage.label(g > 0)  # type: ignore[misc]  # scipy stubs
    assert k == n, f"expected {n} markers, found {k}"
    c = ndimage.center_of_mass(g, labels, range(1, k + 1))
    return np.asarray(c, dtype=np.float64)[:, ::-1]


def match(found: np.ndarray, want: np.ndarray) -> np.ndarray:
    d = np.linalg.norm(found[:, None] - want[None], axis=-1)
    return found[d.argmin(axis=0)]


def grid_points(cam: PinholeCamera, depth_mm: float, margin_px: float) -> np.ndarray:
    """World points (mm) whose images form a 5x5 grid reaching the corners."""
    xs = np.linspace(margin_px, cam.width - 1 - margin_px, 5)
    ys = np.linspace(margin_px, cam.height - 1 - margin_px, 5)
    px = np.stack(np.meshgrid(xs, ys), -1).reshape(-1, 2)
    d_cam = np.c_[(px[:, 0] - cam.cx) / cam.fx, (px[:, 1] - cam.cy) / cam.fy, np.ones(len(px))]
    d_cam *= depth_mm
    return d_cam @ cam.T_world_cam[:3, :3].T + cam.T_world_cam[:3, 3]


def test_principal_pixel_formula() -> None:
    assert principal_pixel(127.5, 127.5, 256, 256) == (0.0, 0.0)
    assert principal_pixel(100.0, 150.0, 256, 200) == (27.5, -50.5)


@pytest.mark.parametrize("which", ["view", "rig"])
def test_marker_projects_within_0p1_px(which: str) -> None:
    W, H = 128, 96
    fx, fy, cx, cy = 150.0, 160.0, 70.3, 40.8  # principal point well off centre
    depth = 500.0
    radius = 4.0 * depth / fx  # ~4 px spheres
    if which == "view":
        T = look_at([120.0, -450.0, 80.0], [0.0, 0.0, 0.0], up=[0.0, 0.0, 1.0])
        cam = PinholeCamera(fx, fy, cx, cy, W, H, T)
        pts = grid_points(cam, depth, margin_px=5.0)
        sim = SimRig(marker_scene(pts, radius, cam.T_world_cam[:3, 2]), RigConfig(),
                     max_frame_px=256)
        img = sim.render(cam)
    else:
        rig = RigConfig(camera=CameraIntrinsics(width=W, height=H, fx=fx, fy=fy, cx=cx, cy=cy),
                        gantry=GantryConfig(cop_offset_mm=(3.0, 20.0, -5.0)))
        # Aim with pan/tilt first, then place markers in front of the resulting camera.
        probe = SimRig(SceneConfig(lights=[], objects=[]), rig, max_frame_px=256)
        probe.set_joint_positions({"x": 200.0, "y": -100.0, "pan": 0.3, "tilt": 0.15})
        cam = probe.rig_camera()
        probe.close()
        pts = grid_points(cam, depth, margin_px=5.0)
        sim = SimRig(marker_scene(pts, radius, cam.T_world_cam[:3, 2]), rig, max_frame_px=256)
        sim.set_joint_positions({"x": 200.0, "y": -100.0, "pan": 0.3, "tilt": 0.15})
        img = sim.render("rig_cam")
    want = project(cam, pts)
    got = match(centroids(img, len(pts)), want)
    err = np.linalg.norm(got - want, axis=-1)
    sim.close()
    print(f"{which}: max {err.max():.4f} px, mean {err.mean():.4f} px")
    assert err.max() < 0.1, f"max reprojection error {err.max():.3f} px (mean {err.mean():.3f})"


def test_rig_pose_convention() -> None:
    """At home the rig camera looks along world +y, image right = +x, image down = -z."""
    sim = SimRig(SceneConfig(lights=[], objects=[]), RigConfig(), max_frame_px=256)
    T = sim.camera_pose("mm")
    np.testing.assert_allclose(T[:3, :3], [[1, 0, 0], [0, 0, 1], [0, -1, 0]], atol=1e-12)
    np.testing.assert_allclose(T[:3, 3], [0, -500, 0], atol=1e-9)
    sim.set_joint_positions({"x": 250.0, "y": 100.0})  # mm
    pan, tilt = sim.aim_at([0.0, 0.0, 0.0])
    cam = sim.rig_camera()
    np.testing.assert_allclose(project(cam, np.zeros((1, 3)))[0], [cam.cx, cam.cy], atol=1e-6)
    assert pan > 0 and tilt < 0  # turn towards -x, tilt down
    sim.close()


def test_aim_at_honours_a_misaligned_head() -> None:
    rig = RigConfig(gantry=GantryConfig(cop_offset_mm=(4.0, 25.0, -3.0),
                                        pan_axis_tilt_deg=(1.5, -0.8),
                                        tilt_axis_tilt_deg=(0.7, 1.2),
                                        camera_rotation_deg=(0.5, -0.3, 0.8)))
    sim = SimRig(SceneConfig(lights=[], objects=[]), rig, max_frame_px=256)
    target = np.array([20.0, 5.0, -15.0])
    for x, y in ((-400.0, 200.0), (300.0, -200.0)):  # mm
        sim.set_joint_positions({"x": x, "y": y})
        sim.aim_at(target)
        cam = sim.rig_camera()
        np.testing.assert_allclose(project(cam, target[None])[0], [cam.cx, cam.cy], atol=1e-6)
    sim.close()
