"""Each effect does what its model says; an effect the scene does not list never runs."""

from __future__ import annotations

import math
from typing import Any

import cv2
import mujoco
import numpy as np
import pytest
from scipy import ndimage

from lightslab.lightfield import PinholeCamera, look_at
from lightslab.simulation import (
    EFFECTS,
    CameraIntrinsics,
    EffectConfig,
    LightConfig,
    ObjectConfig,
    RigConfig,
    SceneConfig,
    SimRig,
)
from lightslab.simulation._effects import HOOKS, Effect

W, H = 128, 96
FX = 200.0


def cam_at(eye: tuple[float, float, float] = (0.0, -500.0, 0.0), fx: float = FX) -> PinholeCamera:
    return PinholeCamera(fx, fx, (W - 1) / 2, (H - 1) / 2, W, H,
                         look_at(list(eye), [eye[0], 0.0, eye[2]], up=[0.0, 0.0, 1.0]))


def effect(**params: Any) -> EffectConfig:
    return EffectConfig.model_validate(params)


def flat_scene(gray: float, effects: list[dict[str, Any]] | None = None) -> SceneConfig:
    """A self-lit grey wall filling the view (at y = 0)."""
    wall = ObjectConfig(kind="card", size_mm=(4000.0, 4000.0), rgba=(gray, gray, gray, 1.0),
                        emission=1.0, specular=0.0, on_turntable=False)
    return SceneConfig(objects=[wall], lights=[], surround=False, platter_z_mm=None, ambient=0.0,
                       effects=[EffectConfig.model_validate(e) for e in effects or []])


def disc(p: np.ndarray, radius_mm: float, facing: np.ndarray) -> ObjectConfig:
    return ObjectConfig(kind="cylinder", pos_mm=tuple(p), size_mm=(radius_mm, 0.01),
                        zaxis=tuple(facing), rgba=(1, 1, 1, 1), emission=1.0, specular=0.0,
                        on_turntable=False)


def marker_scene(points: np.ndarray, radius_mm: float, facing: np.ndarray,
                 effects: list[dict[str, Any]] | None = None) -> SceneConfig:
    return SceneConfig(objects=[disc(p, radius_mm, facing) for p in points], lights=[],
                       surround=False, platter_z_mm=None, ambient=0.0,
                       effects=[EffectConfig.model_validate(e) for e in effects or []])


def blobs(img: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per blob: centroid (x, y), variance along x and y (intensity weighted)."""
    g = img.astype(np.float64).mean(-1)
    labels, n = ndimage.label(g > 0)  # type: ignore[misc]  # scipy stubs
    idx = range(1, n + 1)
    c = np.asarray(ndimage.center_of_mass(g, labels, idx), dtype=np.float64)[:, ::-1]
    ys, xs = np.mgrid[0:g.shape[0], 0:g.shape[1]]
    var = []
    for k, (cx, cy) in zip(idx, c, strict=True):
        m = labels == k
        w = g[m]
        var.append((np.sum(w * (xs[m] - cx) ** 2) / w.sum(),
                    np.sum(w * (ys[m] - cy) ** 2) / w.sum()))
    v = np.array(var)
    return c, v[:, 0], v[:, 1]


# -- framework -------------------------------------------------------------------------------
def _raiser(name: str) -> Any:
    def fail(*args: object, **kwargs: object) -> None:
        raise AssertionError(f"unlisted effect code ran: {name}")

    return fail


SMALL_PARAMS: dict[str, dict[str, Any]] = {
    "depth_of_field": {"samples": 2},
    "motion_blur": {"samples": 2, "exposure_s": 0.01},
    "lens_distortion": {"coeffs": [-0.05, 0, 0, 0, 0, 0, 0, 0]},
}


def test_no_effects_runs_no_effect_code_and_no_dynamics(monkeypatch: pytest.MonkeyPatch) -> None:
    for cls in [Effect, *EFFECTS.values()]:
        for hook in HOOKS:
            if hook in cls.__dict__:
                monkeypatch.setattr(cls, hook, _raiser(f"{cls.__name__}.{hook}"))
    monkeypatch.setattr(mujoco, "mj_step", _raiser("mj_step"))
    sim = SimRig(flat_scene(0.5), RigConfig(camera=CameraIntrinsics(width=W, height=H)),
                 max_frame_px=256)
    img = sim.render()
    assert img.shape == (H, W, 3) and int(img[H // 2, W // 2, 0]) == 128
    assert sim.render(cam_at()).mean() == pytest.approx(128, abs=0.5)
    sim.set_joint_targets({"x": 10.0, "pan": 0.05})
    sim.step(0.5)
    assert sim.joint_positions()["x"] == pytest.approx(10.0)
    sim.close()


@pytest.mark.parametrize("name", sorted(EFFECTS))
def test_only_the_listed_effect_runs(name: str, monkeypatch: pytest.MonkeyPatch) -> None:
    calls: dict[str, int] = {}
    for other, cls in EFFECTS.items():
        for hook in HOOKS:
            if hook not in cls.__dict__:
                continue
            if other != name:
                monkeypatch.setattr(cls, hook, _raiser(f"{cls.__name__}.{hook}"))
            else:
                orig = cls.__dict__[hook]

                def counted(*a: Any, _orig: Any = orig, _h: str = hook, **k: Any) -> Any:
                    calls[_h] = calls.get(_h, 0) + 1
                    return _orig(*a, **k)

                monkeypatch.setattr(cls, hook, counted)
    if name != "servo_dynamics":
        monkeypatch.setattr(mujoco, "mj_step", _raiser("mj_step"))
    effect = {"name": name, **SMALL_PARAMS.get(name, {})}
    sim = SimRig(flat_scene(0.5, [effect]), RigConfig(camera=CameraIntrinsics(width=W, height=H)),
                 max_frame_px=256)
    sim.render()
    sim.set_joint_targets({"x": 10.0})
    sim.step(0.05)
    sim.render(cam_at())
    sim.close()
    assert calls, f"{name}: none of its stages ran"


# -- optics ----------------------------------------------------------------------------------
@pytest.mark.parametrize(("with_dof", "supersample"), [(False, 1), (True, 1), (False, 2)])
def test_lens_distortion_moves_points_where_opencv_puts_them(with_dof: bool,
                                                             supersample: int) -> None:
    """Also with a finite aperture focused on the markers (sheared aperture samples share
    the oversized canvas)."""
    coeffs = [-0.4, 0.12, 0.002, -0.0015, 0.0, 0.02, 0.0, 0.0]  # k1 k2 p1 p2 k3 k4 k5 k6
    cam = cam_at()
    depth = 500.0
    xs = np.linspace(8, W - 9, 5)
    ys = np.linspace(8, H - 9, 4)
    px = np.stack(np.meshgrid(xs, ys), -1).reshape(-1, 2)  # undistorted pixel positions
    pc = np.c_[(px - [cam.cx, cam.cy]) / FX, np.ones(len(px))] * depth
    pts = pc @ cam.T_world_cam[:3, :3].T + cam.T_world_cam[:3, 3]
    radius = 2.5 * depth / FX
    want, _ = cv2.projectPoints(pc, np.zeros(3), np.zeros(3), cam.K, np.array(coeffs))
    want = want.reshape(-1, 2)
    effects: list[dict[str, Any]] = [{"name": "lens_distortion", "model": "opencv8",
                                      "coeffs": coeffs, "supersample": supersample}]
    if with_dof:
        effects.append({"name": "depth_of_field", "aperture_mm": 15.0, "focus_mm": depth,
                        "samples": 6})
    scene = marker_scene(pts, radius, cam.T_world_cam[:3, 2], effects)
    sim = SimRig(scene, max_frame_px=512)
    img = sim.render(cam)
    sim.close()
    c, _, _ = blobs(img)
    assert len(c) == len(pts)
    got = c[np.linalg.norm(c[:, None] - want[None], axis=-1).argmin(axis=0)]
    err = np.linalg.norm(got - want, axis=-1)
    moved = np.linalg.norm(want - px, axis=-1)
    assert moved.max() > 3.0  # the model really moves the corners
    print(f"distortion: moved up to {moved.max():.2f} px, error max {err.max():.3f} px")
    tol = 0.15 if supersample == 1 else 0.06  # box-filtered resampling is sharper
    assert err.max() < tol, f"distorted markers off by up to {err.max():.3f} px"


def test_vignetting_follows_cos4_and_polynomial() -> None:
    k = (-0.2, 0.05, 0.0)
    plain = SimRig(flat_scene(0.8), max_frame_px=256)
    vig = SimRig(flat_scene(0.8, [{"name": "vignetting", "cos4": True, "k": list(k)}]),
                 max_frame_px=256)
    cam = cam_at()
    a = plain.render(cam).astype(np.float64)
    b = vig.render(cam).astype(np.float64)
    ys, xs = np.mgrid[0:H, 0:W]
    dx, dy = (xs - cam.cx) / FX, (ys - cam.cy) / FX
    r2 = ((xs - cam.cx) ** 2 + (ys - cam.cy) ** 2) / (0.25 * (W**2 + H**2))
    V = (1 + dx**2 + dy**2) ** -2 * (1 + k[0] * r2 + k[1] * r2**2 + k[2] * r2**3)
    np.testing.assert_allclose(b[..., 0], a[..., 0] * V, atol=0.51)
    assert b[0, 0, 0] < 0.8 * a[0, 0, 0]
    plain.close()
    vig.close()


def test_exposure_and_gain_scale_and_saturate() -> None:
    cam = cam_at()
    base = SimRig(flat_scene(0.3), max_frame_px=256).render(cam).astype(float).mean()
    long = SimRig(flat_scene(0.3, [{"name": "exposure_gain", "exposure_s": 0.02,
                                    "reference_exposure_s": 0.01}]), max_frame_px=256)
    gain = SimRig(flat_scene(0.3, [{"name": "exposure_gain", "gain_db": 20 * math.log10(1.5)}]),
                  max_frame_px=256)
    sat = SimRig(flat_scene(0.3, [{"name": "exposure_gain", "gain_db": 20.0}]), max_frame_px=256)
    assert long.render(cam).astype(float).mean() == pytest.approx(2 * base, abs=1.0)
    assert gain.render(cam).astype(float).mean() == pytest.approx(1.5 * base, abs=1.0)
    assert sat.render(cam).min() == 255


def test_noise_has_the_configured_variance() -> None:
    cam = cam_at()
    clean = SimRig(flat_scene(0.5), max_frame_px=256).render(cam).astype(np.float64)
    S = float(clean.mean())
    full_well, read = 2000.0, 2.0
    sim = SimRig(flat_scene(0.5, [{"name": "noise", "full_well_e": full_well,
                                   "read_sigma_dn": read}]), max_frame_px=256)
    d = np.concatenate([(sim.render(cam).astype(np.float64) - clean).ravel() for _ in range(3)])
    want = S * 255.0 / full_well + read**2 + 1.0 / 12.0
    assert d.var() == pytest.approx(want, rel=0.05), (d.var(), want)
    assert abs(d.mean()) < 0.1
    only_read = SimRig(flat_scene(0.5, [{"name": "noise", "shot": False, "read_sigma_dn": 1.5}]),
                       max_frame_px=256)
    d2 = only_read.render(cam).astype(np.float64) - clean
    assert d2.var() == pytest.approx(1.5**2 + 1 / 12, rel=0.08)


def test_defocus_blur_grows_with_distance_from_focal_plane() -> None:
    focus, aperture = 500.0, 20.0
    depths = np.array([300.0, 400.0, 500.0, 650.0, 900.0])
    cam = cam_at()
    C = cam.centre
    xs = np.linspace(14, W - 15, len(depths))
    pts = np.array([C + np.array([(x - cam.cx) / FX * z, z, 0.0]) for x, z in zip(xs, depths,
                                                                                  strict=True)])
    radii = 1.5 * depths / FX  # 1.5 px discs at every depth
    objs = [disc(p, r, np.array([0.0, -1.0, 0.0])) for p, r in zip(pts, radii, strict=True)]
    base = dict(objects=objs, lights=[], surround=False, platter_z_mm=None, ambient=0.0)
    sharp = SimRig(SceneConfig(**base), max_frame_px=256).render(cam)  # type: ignore[arg-type]
    dof = SimRig(SceneConfig(**base, effects=[effect(  # type: ignore[arg-type]
        name="depth_of_field", aperture_mm=aperture, focus_mm=focus, samples=96)]),
        max_frame_px=256).render(cam)
    c0, vx0, vy0 = blobs(sharp)
    c1, vx1, vy1 = blobs(dof)
    order0, order1 = np.argsort(c0[:, 0]), np.argsort(c1[:, 0])
    # A uniform disc of diameter c has variance c^2/16 per axis.
    var_sharp = (vx0 + vy0)[order0] / 2
    var_dof = (vx1 + vy1)[order1] / 2
    coc_meas = 4 * np.sqrt(np.maximum(var_dof - var_sharp, 0.0))
    coc_model = aperture * FX * np.abs(1 / focus - 1 / depths)
    print("circle of confusion px, measured:", coc_meas.round(2), "model:", coc_model.round(2))
    near_focus = depths == focus
    assert coc_meas[near_focus][0] < 0.5
    np.testing.assert_allclose(coc_meas[~near_focus], coc_model[~near_focus], rtol=0.2)
    # Blur grows with distance from the focal plane on each side.
    assert coc_meas[0] > coc_meas[1] > coc_meas[2] < coc_meas[3] < coc_meas[4]


# -- motion ----------------------------------------------------------------------------------
def test_motion_blur_streaks_over_the_exposure() -> None:
    exposure, speed_mm_s, fx = 0.1, 200.0, 300.0
    rig = RigConfig(camera=CameraIntrinsics(width=W, height=H, fx=fx, fy=fx))
    scene = marker_scene(np.zeros((1, 3)), 1.0 * 500 / fx, np.array([0.0, -1.0, 0.0]),
                         [{"name": "motion_blur", "exposure_s": exposure, "samples": 24}])
    still = SimRig(marker_scene(np.zeros((1, 3)), 1.0 * 500 / fx, np.array([0.0, -1.0, 0.0])),
                   rig, max_frame_px=256).render()
    sim = SimRig(scene, rig, max_frame_px=256)
    sim.set_joint_targets({"x": 200.0})  # slews at the rig's 200 mm/s
    t0 = sim.time_s
    img = sim.render()
    assert sim.time_s == pytest.approx(t0 + exposure)
    c, vx, vy = blobs(img)
    _, vx0, vy0 = blobs(still)
    L_model = speed_mm_s * exposure / 500.0 * fx  # px; the image moves towards -x
    L_meas = math.sqrt(12 * (vx[0] - vx0[0]))  # a box of length L has variance L^2/12
    assert L_meas == pytest.approx(L_model, rel=0.1)
    assert c[0, 0] == pytest.approx((W - 1) / 2 - L_model / 2, abs=0.5)
    assert vy[0] == pytest.approx(vy0[0], abs=0.1)


def settle_time(damping: float, step_mm: float = 50.0, tol_mm: float = 0.5) -> float:
    scene = SceneConfig(objects=[], lights=[], effects=[effect(
        name="servo_dynamics", kp_linear=2000.0, damping_linear=damping)])
    sim = SimRig(scene, max_frame_px=256)
    sim.set_joint_targets({"x": step_mm})
    dt = 0.002
    last_out = 0.0
    xs = []
    for k in range(2000):
        sim.step(dt)
        x = sim.joint_positions()["x"]
        xs.append(x)
        if abs(x - step_mm) > tol_mm:
            last_out = (k + 1) * dt
    sim.close()
    assert abs(xs[-1] - step_mm) < tol_mm
    return last_out


def test_settle_time_lengthens_as_damping_falls() -> None:
    times = {c: settle_time(c) for c in (120.0, 50.0, 20.0)}
    print("settle time (s) by damping (N s/m):", times)
    assert times[120.0] < times[50.0] < times[20.0]
    # Underdamped second-order envelope: t ~ ln(A / tol) / (zeta * omega) = 2 m ln(A/tol) / c.
    m = 2.0 + 1.0 + 0.5 + 0.25
    for c in (50.0, 20.0):
        assert times[c] == pytest.approx(2 * m * math.log(0.05 / 5e-4) / c, rel=0.3)


def test_servo_rings_and_camera_vibrates() -> None:
    scene = SceneConfig(objects=[], lights=[], effects=[effect(
        name="servo_dynamics", kp_linear=2000.0, damping_linear=10.0)])
    sim = SimRig(scene, max_frame_px=256)
    sim.set_joint_targets({"x": 50.0})
    peak = 0.0
    for _ in range(300):
        sim.step(0.002)
        peak = max(peak, sim.camera_pose("mm")[0, 3])
    assert peak > 55.0  # overshoot beyond 50 mm
    assert sim.is_moving()
    sim.close()


def test_backlash_stops_axis_width_apart_from_the_two_sides() -> None:
    scene = SceneConfig(objects=[], lights=[], effects=[effect(
        name="backlash", width={"x": 2.0, "pan": 0.5})])
    sim = SimRig(scene, max_frame_px=256)

    def approach(via: float, to: float) -> float:
        sim.set_joint_targets({"x": via})
        sim.settle()
        sim.set_joint_targets({"x": to})
        sim.settle()
        return sim.joint_positions()["x"]

    from_above = approach(10.0, 5.0)  # mm
    from_below = approach(0.0, 5.0)
    assert from_above - from_below == pytest.approx(2.0, abs=1e-9)
    assert from_above == pytest.approx(6.0, abs=1e-9)
    sim.close()
    none = SimRig(SceneConfig(objects=[], lights=[]), max_frame_px=256)
    none.set_joint_targets({"x": 10.0})
    none.settle()
    none.set_joint_targets({"x": 5.0})
    none.settle()
    assert none.joint_positions()["x"] == pytest.approx(5.0)
    none.close()


def test_flicker_scales_the_hub_lights() -> None:
    wall = ObjectConfig(kind="card", size_mm=(4000.0, 4000.0), rgba=(0.6, 0.6, 0.6, 1.0),
                        specular=0.0, on_turntable=False)
    light = LightConfig(pos_mm=(0.0, -300.0, 0.0), target_mm=(0.0, 0.0, 0.0), diffuse=0.4,
                        specular=0.0)
    scene = SceneConfig(objects=[wall], lights=[light], surround=False, platter_z_mm=None,
                        ambient=0.0, effects=[effect(name="flicker", amplitude=0.3,
                                                     frequency_hz=1.0)])
    sim = SimRig(scene, max_frame_px=256)
    cam = cam_at()
    a = sim.render(cam).astype(np.float64)  # t = 0: scale 1
    sim.step(0.25)  # sin(pi/2): scale 1.3
    b = sim.render(cam).astype(np.float64)
    sim.step(0.5)  # scale 0.7
    c = sim.render(cam).astype(np.float64)
    sim.close()
    centre = (slice(H // 2 - 10, H // 2 + 10), slice(W // 2 - 10, W // 2 + 10))
    assert a[centre].mean() > 40
    assert b[centre].mean() / a[centre].mean() == pytest.approx(1.3, rel=0.03)
    assert c[centre].mean() / a[centre].mean() == pytest.approx(0.7, rel=0.03)
