"""Rig/scene/recipe files: defaults load, bad input names the file and line; MJCF has
the joints, limits and actuators; the ``lightslab sim`` commands work end to end."""

from __future__ import annotations

import json
from pathlib import Path

import mujoco
import numpy as np
import pytest
from typer.testing import CliRunner

from lightslab.cli import app
from lightslab.lightfield import PinholeCamera, RigFileError, look_at
from lightslab.simulation import (
    JOINT_NAMES,
    ConfigError,
    RigConfig,
    SimRig,
    load_recipe,
    load_rig,
    load_scene,
)

REPO = Path(__file__).resolve().parents[1]


def test_shipped_configs_load() -> None:
    rig = load_rig(REPO / "configs" / "rigs" / "sim.yaml")
    assert rig.gantry.x_travel_mm == (-500.0, 500.0) and rig.gantry.y_travel_mm == (-250.0, 250.0)
    for path in sorted((REPO / "configs" / "scenes").glob("*.yaml")):
        load_scene(path)
    recipe = load_recipe(REPO / "configs" / "recipes" / "default.yaml")
    assert recipe.turntable_deg == [0.0, 90.0, 180.0, 270.0]


def test_rig_file_is_one_schema(tmp_path: Path) -> None:
    """The simulator reads every section of the rig file: a bad ``devices:`` section or a
    misspelt top-level key is refused at its line, exactly as the drivers refuse it."""
    p = tmp_path / "rig.yaml"
    p.write_text("gantry:\n  standoff_mm: 600\n")
    assert load_rig(p).gantry.standoff_mm == 600.0
    p.write_text("gantry:\n  standoff_mm: 600\ndevices:\n  gantry: {port: /dev/ttyUSB0}\n")
    with pytest.raises(RigFileError, match=rf"^{p}:3:1: devices.joints: Field required; "
                       rf"{p}:4:3: devices.gantry: unknown key"):
        load_rig(p)
    p.write_text("gantyr:\n  standoff_mm: 600\n")
    with pytest.raises(RigFileError, match=rf"^{p}:1:1: gantyr: unknown key \(did you mean "
                       r"'gantry'\?\)$"):
        load_rig(p)


def test_errors_name_file_and_line(tmp_path: Path) -> None:
    p = tmp_path / "scene.yaml"
    p.write_text("name: s\nobjects:\n  - kind: box\n    size_mm: [1, 2, 3]\n  - kind: sphere\n"
                 "    colour: [1, 0, 0]\n")
    with pytest.raises(ConfigError, match=rf"{p}:6:5: objects.1.colour: unknown key"):
        load_scene(p)
    p.write_text("name: s\neffects:\n  - name: noise\n    read_sigma_dn: -1\n")
    with pytest.raises(ConfigError,
                       match=rf"{p}:4:20: effects.0.read_sigma_dn: Input should be greater"):
        load_scene(p)
    p.write_text("name: s\neffects:\n  - name: nosie\n")
    with pytest.raises(ConfigError, match=rf"{p}:3:11: effects.0.name: unknown effect 'nosie'"):
        load_scene(p)
    p.write_text("name: s\nobjects: [\n")
    with pytest.raises(ConfigError, match=rf"^{p}:3:1: YAML syntax error: [^\n]+$"):
        load_scene(p)
    p.write_text("name: s\nobjects:\n  - kind: box\n    size_mm: [10, -20, 10]\n")
    with pytest.raises(ConfigError, match=rf"^{p}:4:14: objects.0.size_mm: sizes must be "
                       "positive"):
        load_scene(p)
    p.write_text("name: s\nname: t\n")
    with pytest.raises(ConfigError, match=rf"^{p}:2:1: name: key given twice$"):
        load_scene(p)
    r = tmp_path / "rig.yaml"
    r.write_text("gantry:\n  x_travel_mm: [500, -500]\n")
    with pytest.raises(RigFileError, match=rf"{r}:2:16: gantry.x_travel_mm: range must be"):
        load_rig(r)


def test_mjcf_joints_limits_actuators_and_units() -> None:
    sim = SimRig(REPO / "configs" / "scenes" / "default.yaml", max_frame_px=256)
    m = sim.model
    for name in JOINT_NAMES:
        j = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, name)
        a = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_ACTUATOR, name)
        assert j >= 0 and a >= 0 and m.jnt_limited[j]
        np.testing.assert_allclose(m.actuator_ctrlrange[a], m.jnt_range[j])
    lim = sim.joint_limits()
    # Public joints in mm (x, y) and rad; MuJoCo keeps metres inside.
    assert lim["x"] == pytest.approx((-500.0, 500.0)) and lim["y"] == pytest.approx((-250, 250))
    assert m.jnt_range[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, "x")] == \
        pytest.approx((-0.5, 0.5))
    with pytest.raises(ValueError, match=r"joint x: 600 mm is outside"):
        sim.set_joint_targets({"x": 600.0})
    with pytest.raises(ValueError, match="unknown joint"):
        sim.set_joint_targets({"z": 0.0})
    # Lights ride the turntable (the hub of fig. 10).
    turntable = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "turntable")
    assert (m.light_bodyid == turntable).all()
    sim.close()


def test_kinematic_motion_profile() -> None:
    sim = SimRig(REPO / "configs" / "scenes" / "default.yaml", max_frame_px=256)
    sim.set_joint_targets({"x": 100.0, "pan": 1.0})
    sim.step(0.25)  # 200 mm/s, 90 deg/s
    q = sim.joint_positions()
    assert q["x"] == pytest.approx(50.0) and q["pan"] == pytest.approx(np.radians(22.5))
    assert sim.is_moving()
    t = sim.settle()
    assert not sim.is_moving() and t == pytest.approx(1.0 / np.radians(90) - 0.25, abs=0.015)
    assert sim.camera_pose("mm")[0, 3] == pytest.approx(100.0)
    sim.close()


def test_misaligned_head_moves_the_centre_of_projection() -> None:
    aligned = SimRig(REPO / "configs" / "scenes" / "default.yaml", max_frame_px=256)
    rig = RigConfig.model_validate({"gantry": {"cop_offset_mm": [0, 30, 0]}})
    offset = SimRig(REPO / "configs" / "scenes" / "default.yaml", rig, max_frame_px=256)
    for sim in (aligned, offset):
        sim.set_joint_positions({"pan": 0.5})
    # On-axis COP stays put while panning; an offset one swings round the pan axis.
    np.testing.assert_allclose(aligned.camera_pose("mm")[:3, 3], [0, -500, 0], atol=1e-9)
    c = offset.camera_pose("mm")[:3, 3]
    np.testing.assert_allclose(c, [-30 * np.sin(0.5), -500 + 30 * np.cos(0.5), 0], atol=1e-9)
    aligned.close()
    offset.close()


def test_cli_render_view_and_slab(tmp_path: Path) -> None:
    runner = CliRunner()
    scene = REPO / "configs" / "scenes" / "default.yaml"
    cam = PinholeCamera(60.0, 60.0, 31.5, 23.5, 64, 48,
                        look_at([100.0, -450.0, 50.0], [0, 0, 0], up=[0.0, 0.0, 1.0]))
    cam.save(tmp_path / "cam.json")
    res = runner.invoke(app, ["sim", "render-view", str(scene), "--camera",
                              str(tmp_path / "cam.json"), "--out", str(tmp_path / "v.png")])
    assert res.exit_code == 0, res.output
    import imageio.v3 as iio

    img = iio.imread(tmp_path / "v.png")
    assert img.shape == (48, 64, 3) and img.std() > 5
    res = runner.invoke(app, ["sim", "render-slab", str(scene), "--uv-samples", "2", "3",
                              "--st-samples", "16", "12", "--out", str(tmp_path / "lf")])
    assert res.exit_code == 0, res.output
    from lightslab.lightfield import _store

    lf = _store.open_lightfield(tmp_path / "lf")
    assert lf.samples[0].shape == (3, 2, 12, 16, 3)
    recipe = tmp_path / "recipe.yaml"
    recipe.write_text("uv_samples: [2, 2]\nst_samples: [8, 8]\nturntable_deg: [0, 90]\n")
    res = runner.invoke(app, ["sim", "render-slab", str(scene), "--recipe", str(recipe),
                              "--out", str(tmp_path / "lf2")])
    assert res.exit_code == 0, res.output
    lf2 = _store.open_lightfield(tmp_path / "lf2")
    assert len(lf2.slabs) == 2
    # The second slab is in the object frame: the world slab turned by -90 degrees.
    n = lf2.slabs[1].st.plane[:3] / np.linalg.norm(lf2.slabs[1].st.plane[:3])
    np.testing.assert_allclose(np.abs(n), [1.0, 0.0, 0.0], atol=1e-9)
    C = lf2.slabs[1].uv.centroid_xyzw()
    np.testing.assert_allclose(C[:3] / C[3], [-500.0, 0.0, 0.0], atol=1e-9)
    # Bad input: one clear line, exit code 2.
    (tmp_path / "bad.json").write_text(json.dumps({"fx": 1}))
    res = runner.invoke(app, ["sim", "render-view", str(scene), "--camera",
                              str(tmp_path / "bad.json"), "--out", str(tmp_path / "x.png")])
    assert res.exit_code == 2 and "missing keys" in res.output


def test_calibration_board_object_and_pose() -> None:
    """The board renders where ``board_pose`` says: the calibration layer's detector finds
    its corners at the projections of the board's corner points."""
    from lightslab.calibration import detect_corners
    from lightslab.simulation import ObjectConfig, SceneConfig

    board = {"squares": [6, 5], "square_mm": 20.0, "marker_mm": 14.0, "px_per_mm": 10.0,
             "margin_mm": 10.0}
    obj = ObjectConfig(name="board", kind="board", board=board, pos_mm=(10.0, 0.0, 5.0),
                       euler_deg=(0.0, 0.0, 20.0), emission=1.0, specular=0.0)
    sim = SimRig(SceneConfig(objects=[obj], lights=[], surround=False, platter_z_mm=None,
                             ambient=0.0), max_frame_px=512)
    sim.set_joint_positions({"turntable": np.radians(-15.0)})
    spec = sim.board_spec("board")
    T_wb = sim.board_pose("board")
    cam = PinholeCamera(520.0, 520.0, 149.5, 119.5, 300, 240,
                        look_at([30.0, -360.0, 40.0], T_wb[:3, 3] + [70, 0, -60], up=[0, 0, 1.0]))
    img = sim.render(cam)
    det = detect_corners(img, spec)
    P = spec.corner_points_mm().reshape(-1, 3) @ T_wb[:3, :3].T + T_wb[:3, 3]
    T = np.linalg.inv(cam.T_world_cam)
    pc = P @ T[:3, :3].T + T[:3, 3]
    want = np.c_[cam.fx * pc[:, 0] / pc[:, 2] + cam.cx, cam.fy * pc[:, 1] / pc[:, 2] + cam.cy]
    grid = det.grid.reshape(-1, 3)
    seen = grid[:, 2] > 0
    assert seen.sum() >= 10
    err = np.linalg.norm(grid[seen, :2] - want[seen], axis=-1)
    assert err.max() < 0.3, f"board corners off by up to {err.max():.3f} px"
    sim.close()


def test_user_mesh_with_texture(tmp_path: Path) -> None:
    """An OBJ with texture coordinates, relative paths resolved against the scene file."""
    import cv2

    (tmp_path / "quad.obj").write_text(
        "v -50 0 -50\nv 50 0 -50\nv 50 0 50\nv -50 0 50\nv 0 5 0\n"
        "vt 0 0\nvt 1 0\nvt 1 1\nvt 0 1\nvt 0.5 0.5\n"
        "f 1/1 2/2 3/3\nf 1/1 3/3 4/4\nf 1/1 5/5 2/2\nf 2/2 5/5 3/3\n"
        "f 3/3 5/5 4/4\nf 4/4 5/5 1/1\n")
    tex = np.zeros((64, 64, 3), np.uint8)
    tex[:32] = (255, 0, 0)  # top half red, bottom half blue (RGB)
    tex[32:] = (0, 0, 255)
    cv2.imwrite(str(tmp_path / "tex.png"), tex[..., ::-1])
    (tmp_path / "scene.yaml").write_text(
        "name: mesh\nlights: []\nsurround: false\nplatter_z_mm: null\nambient: 0\n"
        "objects:\n  - kind: mesh\n    mesh_path: quad.obj\n    emission: 1\n    specular: 0\n"
        "    texture: {kind: image, path: tex.png}\n")
    sim = SimRig(tmp_path / "scene.yaml", max_frame_px=256)
    cam = PinholeCamera(300.0, 300.0, 31.5, 31.5, 64, 64,
                        look_at([0.0, -500.0, 0.0], [0, 0, 0], up=[0.0, 0.0, 1.0]))
    img = sim.render(cam).astype(int)
    sim.close()
    top, bottom = img[20, 32], img[44, 32]
    assert top[0] > 200 and top[2] < 50, top  # upright: the image's top is up
    assert bottom[2] > 200 and bottom[0] < 50, bottom
    (tmp_path / "bad.yaml").write_text("objects:\n  - kind: mesh\n    mesh_path: nope.obj\n")
    with pytest.raises(ConfigError, match=r"nope\.obj: mesh file not found"):
        SimRig(tmp_path / "bad.yaml", max_frame_px=256)


def test_diffuser_softens_lighting_and_surround_is_black() -> None:
    from lightslab.simulation import SceneConfig

    base = load_scene(REPO / "configs" / "scenes" / "default.yaml")
    soft = SimRig(base.model_copy(update={"diffuser": True}), max_frame_px=256)
    assert soft.model.nlight == 9 * len(base.lights)
    assert not soft.model.light_castshadow.any()
    np.testing.assert_allclose(soft.model.light_diffuse.sum(axis=0),
                               [sum(light.diffuse for light in base.lights)] * 3, rtol=1e-5)
    soft.close()
    empty = SimRig(SceneConfig(objects=[], platter_z_mm=None), max_frame_px=256)
    cam = PinholeCamera(60.0, 60.0, 31.5, 23.5, 64, 48,
                        look_at([0.0, -500.0, 0.0], [0, 0, 0], up=[0.0, 0.0, 1.0]))
    assert empty.render(cam).max() == 0  # black velvet behind, black background
    empty.close()
