"""Calibration scans through the daemon on a misaligned sim rig (centre-of-projection
offset, tilted pan and tilt axes): the lens set, the lens fit, the gantry set planned with
the fitted lens, the gantry fit; the recovered geometry against the sim's truth, and a scan
of that rig using the calibration against its ideal slab."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from lightslab.calibration import BoardSpec, GantryGeometry, LensModel
from lightslab.daemon import DaemonService, DaemonState, ScanRequest, dry_run_report
from lightslab.lightfield import open_lightfield
from lightslab.simulation import SimRig, SlabPlacement, render_ideal_slab

REPO = Path(__file__).resolve().parents[1]
COP_MM = (5.0, -3.0, 5.0)
BOARD = BoardSpec(squares=(10, 7), square_mm=20.0, marker_mm=14.0, px_per_mm=10.0,
                  margin_mm=15.0)
TIME_SCALE = 40.0


def _wait(svc: DaemonService, timeout_s: float = 300.0) -> None:
    end = time.monotonic() + timeout_s
    while svc.state in (DaemonState.SCANNING, DaemonState.PAUSING, DaemonState.COMPLETING,
                        DaemonState.SUSPENDED):
        assert time.monotonic() < end, svc.status()
        time.sleep(0.1)
    assert svc.state == DaemonState.DONE, svc.status()


@pytest.fixture(scope="module")
def rig_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("misaligned")
    rig = yaml.safe_load((REPO / "configs" / "rigs" / "sim.yaml").read_text())
    rig["gantry"].update(cop_offset_mm=list(COP_MM), pan_axis_tilt_deg=[0.5, 0.0],
                         tilt_axis_tilt_deg=[0.0, 0.5])
    rig["camera"] = {"width": 640, "height": 480, "fx": 700, "fy": 700, "cx": 319.5,
                     "cy": 239.5}
    (d / "rig.yaml").write_text(yaml.safe_dump(rig, sort_keys=False))
    (d / "board.yaml").write_text(yaml.safe_dump(BOARD.to_yaml_dict(), sort_keys=False))
    scene = yaml.safe_load((REPO / "configs" / "scenes" / "board.yaml").read_text())
    scene["objects"][0].pop("board")
    scene["objects"][0]["board_yaml"] = "board.yaml"
    (d / "board-scene.yaml").write_text(yaml.safe_dump(scene, sort_keys=False))
    (d / "calibrate.yaml").write_text(
        "kind: calibration\nname: cal\nscene: board-scene.yaml\n"
        "calibration: {board: board.yaml, n_lens_poses: 24, n_gantry_poses: 40}\n")
    return d


@pytest.fixture(scope="module")
def calibration(rig_dir: Path) -> Path:
    svc = DaemonService(rig_dir / "rig.yaml", rig_dir / "state", time_scale=TIME_SCALE)
    svc.start()
    try:
        rec = svc.start_scan(ScanRequest(recipe_path=str(rig_dir / "calibrate.yaml"),
                                         out=str(rig_dir / "cal")))
        assert rec.images_total == 24  # the lens set; the gantry set is planned after the fit
        _wait(svc)
        rec = svc.get_scan(rec.id)
        assert rec.images_done == rec.images_total == 64
    finally:
        svc.close()
    return rig_dir / "cal"


def test_dry_run_of_a_calibration_recipe(rig_dir: Path) -> None:
    lines = dry_run_report(rig_dir / "calibrate.yaml", rig_dir / "rig.yaml")
    assert "calibration, 24 lens poses" in lines[0] and "after the lens fit" in lines[0]
    assert any("inside the rig's limits" in ln for ln in lines)


def test_calibration_scan_recovers_the_misaligned_geometry(rig_dir: Path, calibration: Path) -> None:
    out = calibration
    for name in ("lens.cameramodel", "gantry.yaml", "lens-observations.yaml",
                 "gantry-observations.yaml", "calibration.json"):
        assert (out / name).is_file(), name
    obs = yaml.safe_load((out / "gantry-observations.yaml").read_text())["captures"]
    assert len(obs) == 40 and all((out / c["image"]).is_file() for c in obs)
    lens = LensModel.from_cameramodel(out / "lens.cameramodel")
    assert np.abs(lens.fxy / 700.0 - 1).max() < 0.006
    geom = GantryGeometry.load(out / "gantry.yaml")
    rep = geom.report()
    assert abs(rep["pan_offset_mm"] - np.hypot(COP_MM[0], COP_MM[1])) < 0.5
    assert abs(rep["tilt_offset_mm"] - np.hypot(COP_MM[1], COP_MM[2])) < 0.5
    # every observed pose against the sim's camera, relative to its home pose
    poses = np.array([[c["x_mm"], c["y_mm"], np.radians(c["pan_deg"]), np.radians(c["tilt_deg"]),
                       np.radians(c["turntable_deg"])] for c in obs])
    sim = SimRig(rig_dir / "board-scene.yaml", rig_dir / "rig.yaml")
    try:
        sim.set_joint_positions(dict.fromkeys(("x", "y", "pan", "tilt", "turntable"), 0.0))
        T_home = sim.camera_pose("mm")
        truth = []
        for p in poses:
            sim.set_joint_positions({"x": p[0], "y": p[1], "pan": p[2],
                                     "tilt": p[3], "turntable": p[4]})
            truth.append(np.linalg.inv(T_home) @ sim.camera_pose("mm"))
    finally:
        sim.close()
    T_fit, T_true = geom.T_ref_cam(poses), np.stack(truth)
    assert np.abs(T_fit[:, :3, 3] - T_true[:, :3, 3]).max() < 0.5  # mm
    dR = np.einsum("nji,njk->nik", T_fit[:, :3, :3], T_true[:, :3, :3])
    ang = np.degrees(np.arccos(np.clip((np.trace(dR, axis1=1, axis2=2) - 1) / 2, -1, 1)))
    assert ang.max() < 0.05


def test_a_scan_with_the_calibration_matches_the_ideal_slab(rig_dir: Path,
                                                            calibration: Path) -> None:
    recipe = rig_dir / "scan.yaml"
    recipe.write_text(
        "name: calscan\nuv_samples: [3, 3]\nst_samples: [256, 256]\n"
        "turntable_deg: [0, 90, 180, 270]\n"
        "slab: {uv_x_mm: [-250, 250], uv_y_mm: [-125, 125], st_size_mm: [250, 250]}\n"
        f"scene: {REPO / 'configs' / 'scenes' / 'default.yaml'}\n")
    svc = DaemonService(rig_dir / "rig.yaml", rig_dir / "state2", time_scale=TIME_SCALE,
                        gantry_path=calibration / "gantry.yaml",
                        intrinsics_path=calibration / "lens.cameramodel")
    svc.start()
    try:
        rec = svc.start_scan(ScanRequest(recipe_path=str(recipe), out=str(rig_dir / "scan.lf")))
        _wait(svc)
    finally:
        svc.close()
    lf = open_lightfield(rec.output)
    assert "gantry.yaml" in lf.metadata["geometry"]
    sim = SimRig(REPO / "configs" / "scenes" / "default.yaml", rig_dir / "rig.yaml")
    try:
        # The daemon's world origin is on the turntable axis at the height of the home
        # centre of projection, which the COP offset lifts by its z: the slab it scanned
        # has its st plane there.
        sim.set_joint_positions(dict.fromkeys(("x", "y", "pan", "tilt", "turntable"), 0.0))
        z_cop = float(sim.camera_pose("mm")[2, 3])
        assert z_cop == pytest.approx(COP_MM[2], abs=1e-6)
        ideal = render_ideal_slab(sim, (3, 3), (256, 256), (0.0, 90.0, 180.0, 270.0),
                                  SlabPlacement(uv_x_mm=(-250, 250), uv_y_mm=(-125, 125),
                                                st_size_mm=(250, 250), st_centre_mm=(0.0, z_cop)))
    finally:
        sim.close()
    for a, b in zip(lf.samples, ideal.samples, strict=True):
        mse = np.mean((a.astype(np.float64) - b.astype(np.float64)) ** 2)
        assert 10 * np.log10(255**2 / mse) >= 32.0


def test_a_set_that_mostly_misses_the_board_is_refused(tmp_path: Path) -> None:
    import json

    import cv2

    from lightslab.daemon import RecipeError
    from lightslab.daemon._calibscan import fit_lens

    raw = tmp_path / "raw"
    raw.mkdir()
    for i in range(4):
        cv2.imwrite(str(raw / f"k0_v000_u{i:03d}.png"), np.zeros((120, 160, 3), np.uint8))
        (raw / f"k0_v000_u{i:03d}.json").write_text(json.dumps({
            "image": f"k0_v000_u{i:03d}.png",
            "joints_read_back": dict.fromkeys(("x", "y", "pan", "tilt", "turntable"), 0.0)}))
    with pytest.raises(RecipeError, match="only 0 of 4 lens captures show the board"):
        fit_lens(tmp_path, BOARD, "opencv8", 500.0)
