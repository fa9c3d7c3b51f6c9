"""Through the simulation (lightslab.simulation): keystone-reprojected captures against the
ideal sheared-perspective slab, and board detection on the sim's board object."""

from __future__ import annotations

import os
from collections.abc import Iterator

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
def rig() -> Iterator[SimRig]:
    base = load_rig(DEFAULT_RIG)
    # The acquisition camera resolves the st plane at >= 1 px per st sample (256 x 256).
    cfg = RigConfig(
        gantry=base.gantry, camera=CameraIntrinsics(width=640, height=640, fx=1000, fy=1000)
    )
    r = SimRig(SCENE, cfg)
    yield r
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
        rig.set_joint_positions({"x": X[0], "y": X[2], "turntable": 0.0})  # mm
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


def test_full_pipeline_through_sim_board_and_lens_distortion() -> None:
    """The sim's ChArUco board object on the turntable, the OpenCV8 lens-distortion effect
    and a misaligned head (centre of projection 5 mm off the axes, axes tipped 0.5 deg):
    planned poses -> captures -> detection -> mrcal lens fit -> gantry solve. The solved
    kinematics reproduce the sim's true camera poses."""
    from lightslab.calibration import (
        DetectionError,
        GantryObservation,
        calibrate_intrinsics,
        detect_corners,
        plan_gantry_poses,
        solve_gantry,
    )
    from lightslab.simulation import EffectConfig, ObjectConfig, SceneConfig

    board = {
        "squares": [14, 10],
        "square_mm": 20.0,
        "marker_mm": 14.0,
        "px_per_mm": 5.0,
        "margin_mm": 10.0,
    }
    obj = ObjectConfig(
        name="board",
        kind="board",
        board=board,
        pos_mm=(0.0, 0.0, 0.0),
        euler_deg=(0.0, 0.0, 0.0),
        emission=1.0,
        specular=0.0,
    )
    coeffs = [-0.12, 0.03, 0.0005, -0.0003, 0.0, 0.0, 0.0, 0.0]
    scene = SceneConfig(
        objects=[obj],
        lights=[],
        surround=False,
        platter_z_mm=None,
        ambient=0.0,
        effects=[
            EffectConfig.model_validate(
                {"name": "lens_distortion", "model": "opencv8", "coeffs": coeffs, "supersample": 2}
            )
        ],
    )
    base = load_rig(DEFAULT_RIG)
    gantry = base.gantry.model_copy(
        update={
            "cop_offset_mm": (5.0, -3.0, 5.0),
            "pan_axis_tilt_deg": (0.5, 0.0),
            "tilt_axis_tilt_deg": (0.0, 0.5),
        }
    )
    cfg = RigConfig(gantry=gantry, camera=CameraIntrinsics(width=640, height=480, fx=700, fy=700))
    sim = SimRig(scene, cfg)
    try:
        spec = sim.board_spec("board")
        true_lens = LensModel.opencv8(sim.rig_camera().K, coeffs, 640, 480)
        poses = plan_gantry_poses(spec, true_lens, n_poses=22, seed=1).poses
        sim.set_joint_positions({"x": 0.0, "y": 0.0, "pan": 0.0, "tilt": 0.0, "turntable": 0.0})
        T_world_home = sim.camera_pose("mm")
        obs, dets, truth = [], [], []
        for i, p in enumerate(poses):
            sim.set_joint_positions(
                {"x": p[0], "y": p[1], "pan": p[2], "tilt": p[3], "turntable": p[4]}
            )
            img = sim.render()
            try:
                det = detect_corners(img, spec, source=f"capture {i}")
            except DetectionError:
                continue
            dets.append(det)
            obs.append(GantryObservation(p, det.grid, det.source))
            truth.append(np.linalg.inv(T_world_home) @ sim.camera_pose("mm"))
    finally:
        sim.close()
    assert len(dets) >= 20
    intr = calibrate_intrinsics(dets, spec, "opencv8", distance_mm=500.0, cross_validate=False)
    assert np.abs(intr.lens.fxy / true_lens.fxy - 1).max() < 0.002
    geom = solve_gantry(obs, spec, intr.lens)
    rep = geom.report()
    assert abs(rep["pan_offset_mm"] - np.hypot(5.0, 3.0)) < 0.5
    assert abs(rep["tilt_offset_mm"] - np.hypot(3.0, 5.0)) < 0.5
    T_fit = geom.T_ref_cam(np.stack([o.pose for o in obs]))
    T_true = np.stack(truth)
    assert np.abs(T_fit[:, :3, 3] - T_true[:, :3, 3]).max() < 0.5  # mm
    dR = np.einsum("nji,njk->nik", T_fit[:, :3, :3], T_true[:, :3, :3])
    cos = np.clip((np.trace(dR, axis1=1, axis2=2) - 1) / 2, -1, 1)
    assert np.degrees(np.arccos(cos)).max() < 0.05
