"""Plan and geometry: the daemon's world frame against the simulation's, aiming, slabs per
orientation, soft limits before anything moves, and the motion-profile arithmetic."""

from __future__ import annotations

import itertools
import math
from pathlib import Path

import numpy as np
import pytest

from lightslab.calibration import GantryGeometry
from lightslab.daemon import Recipe, ScanGeometry, build_plan, check_soft_limits, grid_order, trapezoid_s
from lightslab.drivers import SoftLimitError, load_rig_devices
from lightslab.simulation import SimRig, SlabPlacement, slab_for_rig

REPO = Path(__file__).resolve().parents[1]
RIG = REPO / "configs" / "rigs" / "sim.yaml"


@pytest.fixture(scope="module")
def sim() -> SimRig:
    return SimRig(REPO / "configs" / "scenes" / "default.yaml", RIG)


def test_slabs_and_camera_poses_match_the_simulation(sim: SimRig) -> None:
    r = Recipe(uv_samples=(5, 3), st_samples=(32, 24), turntable_deg=[0, 90, 200.5],
               slab={"uv_x_mm": (-300, 200), "uv_y_mm": (-100, 150), "st_size_mm": (200, 150),
                     "st_centre_mm": (10, -5)})
    geom = ScanGeometry.nominal(500.0)
    plan = build_plan(r, geom)
    place = SlabPlacement(uv_x_mm=(-300, 200), uv_y_mm=(-100, 150), st_size_mm=(200, 150),
                          st_centre_mm=(10, -5))
    for k, a in enumerate(r.turntable_deg):
        ref = slab_for_rig(sim, (5, 3), (32, 24), place, a)
        np.testing.assert_allclose(plan.slabs[k].uv.corners_xyzw, ref.uv.corners_xyzw, atol=1e-9)
        np.testing.assert_allclose(plan.slabs[k].st.corners_xyzw, ref.st.corners_xyzw, atol=1e-9)
    for s in plan.steps[::4]:
        sim.set_joint_positions(s.pose())
        np.testing.assert_allclose(geom.T_world_cam(s.pose()), sim.camera_pose("mm"), atol=1e-9)
        # the uv sample is where the camera centre is, and the object centre is on its axis
        T = geom.T_world_cam(s.pose())
        slab = plan.slabs[0]
        X = slab.uv.tex_to_xyzw(slab.index_to_uv(np.array([s.iu, s.iv], float)))
        np.testing.assert_allclose(T[:3, 3], X[:3] / X[3], atol=1e-9)
        d = -T[:3, 3] / np.linalg.norm(T[:3, 3])
        assert np.degrees(np.arccos(np.clip(d @ T[:3, 2], -1, 1))) < 1e-3


def test_world_frame_of_a_tilted_turntable() -> None:
    """On a calibrated gantry whose turntable axis is tilted and offset, world z is the
    axis, the origin lies on it, and turning the table is a rotation about world z."""
    n = GantryGeometry.nominal()
    tilt = np.radians(3.0)
    g = GantryGeometry(n.x_axis * 1.002, n.y_axis, n.pan_dir, n.pan_point_mm, n.tilt_dir,
                       n.tilt_point_mm, np.array([0.02, -math.cos(tilt), math.sin(tilt)]),
                       np.array([12.0, -30.0, 480.0]))
    geom = ScanGeometry.from_gantry(g, "test")
    T_ref_world = np.linalg.inv(geom.T_world_ref)
    axis_ref = T_ref_world[:3, 2]
    np.testing.assert_allclose(axis_ref, g.turntable_dir, atol=1e-12)
    p = T_ref_world[:3, 3] - g.turntable_point_mm
    assert np.linalg.norm(np.cross(p, g.turntable_dir)) < 1e-9  # origin on the axis
    th = np.radians(37.0)
    c, s = math.cos(th), math.sin(th)
    Rz = np.array([[c, -s, 0, 0], [s, c, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]])
    np.testing.assert_allclose(T_ref_world @ Rz, g.T_ref_turntable(np.array([th]))[0] @ T_ref_world,
                               atol=1e-9)


@pytest.mark.parametrize(("nu", "nv", "n"), [(4, 3, 2), (1, 5, 3), (5, 1, 1), (1, 1, 4)])
def test_serpentine_visits_every_image_once_with_neighbour_steps(nu: int, nv: int, n: int) -> None:
    order = grid_order(nu, nv, n, "serpentine")
    assert sorted(order) == sorted((k, iv, iu) for k in range(n) for iv in range(nv)
                                   for iu in range(nu))
    for (k0, v0, u0), (k1, v1, u1) in itertools.pairwise(order):
        if k0 == k1:
            assert abs(v1 - v0) + abs(u1 - u0) == 1
        else:  # a turntable turn: the gantry stays where it is
            assert (v0, u0) == (v1, u1)
    assert grid_order(3, 2, 1, "raster") == [(0, 0, 0), (0, 0, 1), (0, 0, 2), (0, 1, 0),
                                             (0, 1, 1), (0, 1, 2)]


def test_soft_limits_checked_before_anything_moves() -> None:
    devices = load_rig_devices(RIG)
    r = Recipe(uv_samples=(3, 3), slab={"uv_x_mm": (-495, 495), "uv_y_mm": (-100, 100)})
    with pytest.raises(SoftLimitError) as err:
        check_soft_limits(build_plan(r, ScanGeometry.nominal()), devices)
    assert err.value.device == "x" and "step 0" in str(err.value) and "sim.yaml" in str(err.value)
    ok = Recipe(uv_samples=(3, 3), slab={"uv_x_mm": (-480, 480), "uv_y_mm": (-240, 240)})
    check_soft_limits(build_plan(ok, ScanGeometry.nominal()), devices)


def test_trapezoid_profile() -> None:
    assert trapezoid_s(0.0, 1.0, 1.0) == 0.0
    assert trapezoid_s(0.25, 1.0, 1.0) == pytest.approx(1.0)  # triangle: 2 sqrt(d / a)
    assert trapezoid_s(-3.0, 1.0, 1.0) == pytest.approx(4.0)  # d / v + v / a
    assert trapezoid_s(1.0, 1.0, 1.0) == pytest.approx(2.0)  # the boundary case


def test_steps_are_in_mm_and_old_journals_still_load() -> None:
    recipe = Recipe.model_validate({"uv_samples": (3, 2),
                                    "slab": {"uv_x_mm": (-200, 200), "uv_y_mm": (-100, 100)}})
    plan = build_plan(recipe, ScanGeometry.nominal(500.0))
    s = plan.steps[0]
    assert (s.x_mm, s.y_mm) == pytest.approx((-200.0, -100.0))
    assert s.pose()["x"] == s.x_mm  # the drivers take mm for x and y
    old = {**s.to_dict()}
    old["x_m"], old["y_m"] = old.pop("x_mm") / 1e3, old.pop("y_mm") / 1e3
    assert type(s).from_dict(old) == type(s).from_dict(s.to_dict())
