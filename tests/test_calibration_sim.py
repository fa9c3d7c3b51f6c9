"""Through the simulation (lightslab.simulation): keystone-reprojected captures against the
ideal sheared-perspective slab, and board detection on the sim's board object."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np
import pytest

from lightslab.calibration import FILTERS, LensModel, build_keystone_map
from lightslab.simulation import (
    CameraIntrinsics,
    RigConfig,
    SimRig,
    load_rig,
    render_slab_image,
    slab_for_rig,
)
from lightslab.simulation._rig import DEFAULT_RIG

SCENE = DEFAULT_RIG.parents[1] / "scenes" / "default.yaml"


def psnr(a: np.ndarray, b: np.ndarray) -> float:
    mse = float(np.mean((a.astype(np.float64) - b.astype(np.float64)) ** 2))
    return float(10 * np.log10(255.0**2 / max(mse, 1e-12)))


@pytest.fixture(scope="module")
def rig() -> SimRig:
    base = load_rig(DEFAULT_RIG)
    # The acquisition camera resolves the st plane at >= 1 px per st sample (256 x 256).
    cfg = RigConfig(
        gantry=base.gantry, camera=CameraIntrinsics(width=640, height=640, fx=1000, fy=1000)
    )
    r = SimRig(SCENE, cfg)
    yield r  # type: ignore[misc]
    r.close()


def test_reprojected_slab_matches_ideal_slab(rig: SimRig) -> None:
    """Captures at uv samples (gantry x/y), pan/tilt aimed at the object, reprojected
    onto the 256 x 256 st grid, against the ideal sheared-perspective st images."""
    slab = slab_for_rig(rig, uv_samples=(4, 4), st_samples=(256, 256))
    cam = rig.rig_camera()
    lens = LensModel.pinhole(cam.fx, cam.fy, cam.cx, cam.cy, cam.width, cam.height)
    per_filter: dict[str, list[float]] = {f: [] for f in FILTERS}
    for iu, iv in ((0, 0), (3, 3), (1, 2)):
        X = slab.uv.tex_to_xyzw(slab.index_to_uv(np.array([iu, iv], dtype=np.float64)))
        X = X[:3] / X[3]
        rig.set_joint_positions({"x": X[0] / 1000, "y": X[2] / 1000, "turntable": 0.0})
        pan, tilt = rig.aim_at([0.0, 0.0, 0.0])
        assert abs(pan) + abs(tilt) > 0.2  # really a rotated (keystoned) capture
        capture = rig.render()
        T_world_cam = rig.camera_pose("mm")
        # the camera's centre is the uv sample (ideal rig: axes through the COP)
        np.testing.assert_allclose(T_world_cam[:3, 3], X, atol=1e-6)
        ideal = render_slab_image(rig, slab, iv, iu)
        km = build_keystone_map(slab, T_world_cam, lens)
        assert km.coverage == 1.0
        for f in FILTERS:
            per_filter[f].append(psnr(km.apply(capture, f)[km.valid], ideal[km.valid]))
    report = {f: round(float(np.mean(v)), 2) for f, v in per_filter.items()}
    print("PSNR per filter (dB, mean of 3 captures):", report)
    best = max(report.values())
    assert best >= 32.0, report
    # every capture has some filter at >= 32 dB
    for k in range(3):
        assert max(per_filter[f][k] for f in FILTERS) >= 32.0, per_filter
    assert report["nearest"] < report["bilinear"]  # the filters do differ
