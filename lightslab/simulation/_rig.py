"""The simulated rig: one MuJoCo model per scene, cached offscreen renderers.

World API (for the drivers' protocol twins)
-------------------------------------------
``SimRig(scene, rig)`` with joints ``x``, ``y`` (gantry, **mm**), ``pan``, ``tilt``,
``turntable`` (rad), the units of every public boundary (``joint_unit`` in
:mod:`lightslab.lightfield`); MuJoCo's metres stay inside (converted where qpos and ctrl
are written):

* ``set_joint_targets({"x": 100.0, "pan": 0.2})``: command the motors; ``step(dt)`` then
  moves them. Without ``servo_dynamics`` in the scene the motion is kinematic: each motor
  slews towards its target at the rig's speed (``gantry.speed``), joints are placed by
  ``mj_forward``. With it, ``mj_step`` integrates the position servos. ``backlash``
  (listed) puts a dead band between motor and axis.
* ``set_joint_positions(...)``: place joints (and motors, targets) at once, kinematically.
* ``joint_positions()``, ``joint_targets()``, ``joint_limits()`` (mm, rad),
  ``is_moving()``, ``settle()``, ``time_s`` (the rig's clock, s), ``effects.dynamic`` (servo dynamics on).
* ``aim_at(point_world_mm)``: ``(pan_rad, tilt_rad)`` that centre a world point
  (numerically, so a misaligned head is honoured), as the paper's acquisition points at
  the object centre.
* ``render(camera="rig_cam" | PinholeCamera)``: (H, W, 3) uint8 RGB, rows top-first. A
  ``PinholeCamera`` is in the light-field convention: OpenCV frame, translations in
  **mm**. Listed effects apply (see ``_effects``).
* ``camera_pose()``: ``T_world_cam`` of the rig camera (OpenCV frame: x right,
  y down, z forward), translation in mm like every public pose (``unit="m"`` for MuJoCo's
  metres). ``rig_camera()``: the rig
  camera as a ``PinholeCamera`` in mm. ``render_pinhole(ViewSpec)``: one ideal render.
* ``board_pose(name)``: ``T_world_board`` (mm) of a calibration-board object.

World frame (``_config``): z up, the turntable axis is the z axis, the object centre the
origin, the gantry plane ``y = -standoff``; at pan = tilt = 0 the camera looks along +y.

MuJoCo cameras look along -z with +y up; we convert with ``R_mj = R_cv @ diag(1,-1,-1)``.
MuJoCo's ``principalpixel = (px, py)`` moves a point's image by ``(-px, -py)`` (measured
with mujoco 4.0.x), so ``px = (W - 1)/2 - cx`` and ``py = (H - 1)/2 - cy``.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import replace
from pathlib import Path
from typing import Any, Literal

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

import mujoco
import numpy as np
from numpy.typing import NDArray

from lightslab.lightfield import F64, U8, PinholeCamera

from ._config import RigConfig, SceneConfig, load_rig, load_scene
from ._effects import EffectStack, ViewSpec
from ._errors import ConfigError
from ._mjcf import (
    CV_FROM_MJ,
    DEG,
    JOINT_NAMES,
    MM,
    board_size_mm,
    board_spec,
    build_mjcf,
    euler_xyz,
)

DEFAULT_RIG = Path(__file__).resolve().parents[2] / "configs" / "rigs" / "sim.yaml"


def principal_pixel(cx: float, cy: float, width: int, height: int) -> tuple[float, float]:
    """MuJoCo ``principalpixel`` for OpenCV's ``(cx, cy)`` (see the module docstring)."""
    return (width - 1) / 2.0 - cx, (height - 1) / 2.0 - cy


def view_from_camera(camera: PinholeCamera, length_scale: float = MM) -> ViewSpec:
    """A ``PinholeCamera`` (translations in mm by default) as a metre ``ViewSpec``."""
    T = camera.T_world_cam
    return ViewSpec(camera.fx, camera.fy, camera.cx, camera.cy, camera.width, camera.height,
                    T[:3, :3].copy(), T[:3, 3] * length_scale)


def camera_from_view(view: ViewSpec, length_scale: float = 1.0 / MM) -> PinholeCamera:
    T = np.eye(4)
    T[:3, :3] = view.R_world_cv
    T[:3, 3] = view.C_world_m * length_scale
    return PinholeCamera(view.fx, view.fy, view.cx, view.cy, view.width, view.height, T)


def _release_gl_context() -> None:
    """Unbind this thread's EGL context. A context is current in at most one thread, and
    MuJoCo's renderer leaves it bound to the thread that rendered last, so a rig rendered
    from a scan thread could neither be closed from the main thread nor used by the next
    scan's thread (EGL_BAD_ACCESS). Renders make it current again as they start."""
    if os.environ.get("MUJOCO_GL") != "egl":
        return
    from mujoco import egl

    if egl.EGL_DISPLAY is not None:
        egl.EGL.eglMakeCurrent(egl.EGL_DISPLAY, egl.EGL.EGL_NO_SURFACE, egl.EGL.EGL_NO_SURFACE,
                               egl.EGL.EGL_NO_CONTEXT)


class SimRig:
    """The simulated gantry, turntable, object and lights (see the module docstring)."""

    def __init__(self, scene: SceneConfig | str | Path,
                 rig: RigConfig | str | Path | None = None, max_frame_px: int = 2048) -> None:
        self.scene = scene if isinstance(scene, SceneConfig) else load_scene(scene)
        if rig is None:
            rig = DEFAULT_RIG if DEFAULT_RIG.is_file() else RigConfig()
        self.rig = rig if isinstance(rig, RigConfig) else load_rig(rig)
        self.max_frame_px = max(max_frame_px, self.rig.camera.width, self.rig.camera.height)
        mj = build_mjcf(self.rig, self.scene, self.max_frame_px)
        self.mjcf_xml = mj.xml
        try:
            self.model = mujoco.MjModel.from_xml_string(mj.xml, mj.assets)
        except ValueError as exc:
            raise ConfigError(
                f"scene {self.scene.name!r}: MuJoCo rejected the model: {exc}"
            ) from exc
        self.data = mujoco.MjData(self.model)
        self.effects = EffectStack(self.scene.effects)
        self.rng = np.random.default_rng(self.scene.seed)
        self.time_s = 0.0
        self._renderers: dict[tuple[int, int], mujoco.Renderer] = {}
        m = self.model
        self._jnt = {n: mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, n) for n in JOINT_NAMES}
        self._qadr = {n: int(m.jnt_qposadr[j]) for n, j in self._jnt.items()}
        self._act = {n: mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_ACTUATOR, n) for n in JOINT_NAMES}
        #: MuJoCo units (m, rad) per public joint unit (mm, rad).
        self._to_mj = {n: (MM if n in ("x", "y") else 1.0) for n in JOINT_NAMES}
        self._range = {n: (float(m.jnt_range[j, 0]) / self._to_mj[n],
                           float(m.jnt_range[j, 1]) / self._to_mj[n])
                       for n, j in self._jnt.items()}
        sp = self.rig.gantry.speed
        self._speed = {"x": sp.x_mm_s, "y": sp.y_mm_s, "pan": sp.pan_deg_s * DEG,
                       "tilt": sp.tilt_deg_s * DEG, "turntable": sp.turntable_deg_s * DEG}
        self._rig_cam = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_CAMERA, "rig_cam")
        self._view_cam = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_CAMERA, "view_cam")
        self._light_diffuse = m.light_diffuse.copy()
        self._light_specular = m.light_specular.copy()
        zero = dict.fromkeys(JOINT_NAMES, 0.0)
        self._targets = dict(zero)
        self._motor = dict(zero)
        self._output = dict(zero)
        for e in self.effects.by_hook["setup"]:
            e.setup(self.model)
        self._backlash = self.effects.by_hook["filter_output"]
        self._place()

    # -- joints ------------------------------------------------------------------------------
    def _check(self, targets: Mapping[str, float]) -> None:
        for name, value in targets.items():
            if name not in self._range:
                raise ValueError(f"unknown joint {name!r}; joints are {list(JOINT_NAMES)}")
            lo, hi = self._range[name]
            if not (lo - 1e-9 <= value <= hi + 1e-9):
                unit = "mm" if name in ("x", "y") else "rad"
                raise ValueError(f"joint {name}: {value:.6g} {unit} is outside its limits "
                                 f"[{lo:.6g}, {hi:.6g}] {unit}")

    def set_joint_targets(self, targets: Mapping[str, float]) -> None:
        """Command motor positions (mm for x/y, rad for pan/tilt/turntable)."""
        self._check(targets)
        self._targets.update({k: float(v) for k, v in targets.items()})
        if self.effects.dynamic:
            self._apply_ctrl()

    def set_joint_positions(self, positions: Mapping[str, float]) -> None:
        """Place joints at once (kinematic), motors and targets with them (mm, rad)."""
        self._check(positions)
        for k, v in positions.items():
            self._targets[k] = self._motor[k] = self._output[k] = float(v)
        if self.effects.dynamic:
            self.data.qvel[:] = 0.0
            self._apply_ctrl()
        self._place()

    def joint_positions(self) -> dict[str, float]:
        """Actual axis positions (mm for x/y, rad for pan/tilt/turntable)."""
        return {n: float(self.data.qpos[a]) / self._to_mj[n] for n, a in self._qadr.items()}

    def joint_targets(self) -> dict[str, float]:
        """Commanded motor positions (mm, rad)."""
        return dict(self._targets)

    def joint_limits(self) -> dict[str, tuple[float, float]]:
        """Each joint's travel ``(low, high)`` (mm for x/y, rad for the others)."""
        return dict(self._range)

    def is_moving(self, tol: float = 1e-6) -> bool:
        """Whether a motor is short of its target by more than ``tol`` (the joint's unit);
        with servo dynamics, whether an axis is still off by 1e-4 m or rad, or moving."""
        q = self.joint_positions()
        s = self._to_mj
        if self.effects.dynamic:
            return bool(np.abs(self.data.qvel).max() > 1e-4 or
                        any(abs(q[n] - self._targets[n]) * s[n] > 1e-4 for n in JOINT_NAMES))
        return any(abs(self._motor[n] - self._targets[n]) > tol for n in JOINT_NAMES)

    def _filtered(self, name: str, motor: float, previous: float) -> float:
        for e in self._backlash:
            motor = e.filter_output(name, motor, previous)
        return motor

    def _apply_ctrl(self) -> None:
        for n in JOINT_NAMES:
            self._output[n] = self._filtered(n, self._targets[n], self._output[n])
            self.data.ctrl[self._act[n]] = self._output[n] * self._to_mj[n]

    def _place(self) -> None:
        """Write the axis positions into qpos and run ``mj_forward`` (no dynamics)."""
        for n in JOINT_NAMES:
            if not self.effects.dynamic:
                self._output[n] = self._filtered(n, self._motor[n], self._output[n])
            self.data.qpos[self._qadr[n]] = self._output[n] * self._to_mj[n]
        mujoco.mj_forward(self.model, self.data)

    def step(self, dt_s: float) -> None:
        """Advance the world by ``dt_s`` seconds (dynamics only with ``servo_dynamics``)."""
        if dt_s < 0:
            raise ValueError("step: dt_s must be >= 0")
        if self.effects.dynamic:
            # MuJoCo's clock follows ours to within one timestep (no drift on short steps).
            end = self.time_s + dt_s - 0.5 * self.model.opt.timestep
            while self.data.time < end:
                mujoco.mj_step(self.model, self.data)
        else:
            for name in JOINT_NAMES:
                delta = self._targets[name] - self._motor[name]
                lim = self._speed[name] * dt_s
                self._motor[name] += float(np.clip(delta, -lim, lim))
                self._output[name] = self._filtered(name, self._motor[name], self._output[name])
                self.data.qpos[self._qadr[name]] = self._output[name] * self._to_mj[name]
            mujoco.mj_forward(self.model, self.data)
        self.time_s += dt_s

    def settle(self, timeout_s: float = 10.0, dt_s: float = 0.01) -> float:
        """Step until no axis moves; returns the time taken (s)."""
        t = 0.0
        while self.is_moving() and t < timeout_s:
            self.step(dt_s)
            t += dt_s
        return t

    def aim_at(self, point_world_mm: F64 | list[float] | tuple[float, float, float],
               iterations: int = 4) -> tuple[float, float]:
        """Pan and tilt (rad) that put ``point_world_mm`` on the rig camera's principal
        point at the current carriage position (numerical, so offsets and tipped axes are
        honoured); sets them as joint positions and returns them."""
        p = np.asarray(point_world_mm, dtype=np.float64) * MM
        C = self.camera_pose("m")[:3, 3]
        d = p - C
        pan = float(np.arctan2(-d[0], d[1]))
        tilt = float(np.arcsin(d[2] / np.linalg.norm(d)))
        for _ in range(iterations):
            self.set_joint_positions({"pan": pan, "tilt": tilt})
            r = self._aim_residual(p)
            if np.abs(r).max() < 1e-12:
                break
            J = np.zeros((2, 2))
            h = 1e-6
            for k, (dp, dtl) in enumerate(((h, 0.0), (0.0, h))):
                self.set_joint_positions({"pan": pan + dp, "tilt": tilt + dtl})
                J[:, k] = (self._aim_residual(p) - r) / h
            step = np.linalg.solve(J, -r)
            pan, tilt = pan + float(step[0]), tilt + float(step[1])
        self.set_joint_positions({"pan": pan, "tilt": tilt})
        return pan, tilt

    def _aim_residual(self, p_world_m: F64) -> F64:
        T = self.camera_pose("m")
        p_cam = T[:3, :3].T @ (p_world_m - T[:3, 3])
        return p_cam[:2] / p_cam[2]

    # -- calibration boards --------------------------------------------------------------------
    def board_spec(self, name: str) -> Any:
        """The ``BoardSpec`` printed on board object ``name``."""
        for k, obj in enumerate(self.scene.objects):
            if obj.kind == "board" and (obj.name or f"object{k}") == name:
                return board_spec(obj)
        raise ConfigError(f"scene {self.scene.name!r} has no board object named {name!r}")

    def board_pose(self, name: str) -> F64:
        """``T_world_board`` (mm) of board object ``name`` in its current pose (it turns
        with the turntable): the calibration layer's board frame, origin at the top-left
        outer corner of the squares, x right, y down the print, z into the board."""
        spec = self.board_spec(name)
        obj = next(o for k, o in enumerate(self.scene.objects)
                   if o.kind == "board" and (o.name or f"object{k}") == name)
        # From the configured pose (MuJoCo re-centres mesh geoms on their inertia frame).
        body = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY,
                                 "turntable" if obj.on_turntable else "world")
        R_body = self.data.xmat[body].reshape(3, 3)
        R_card = R_body @ euler_xyz(obj.euler_deg)
        p_card = self.data.xpos[body] / MM + R_body @ np.asarray(obj.pos_mm)
        w, h = board_size_mm(spec)
        m = spec.margin_mm
        T = np.eye(4)
        # Card frame: x along the width, y the back normal, z up the print.
        T[:3, :3] = R_card @ np.array([[1.0, 0, 0], [0, 0, 1.0], [0, -1.0, 0]])
        T[:3, 3] = p_card + R_card @ np.array([-w / 2 + m, 0.0, h / 2 - m])
        return T

    # -- cameras ------------------------------------------------------------------------------
    def camera_pose(self, unit: Literal["mm", "m"] = "mm") -> F64:
        """``T_world_cam`` of the rig camera, OpenCV frame, translation in ``unit`` (mm
        by default, as every public pose; ``"m"``: MuJoCo's metres)."""
        T = np.eye(4)
        R_mj = self.data.cam_xmat[self._rig_cam].reshape(3, 3)
        T[:3, :3] = R_mj @ CV_FROM_MJ
        T[:3, 3] = self.data.cam_xpos[self._rig_cam] * (1.0 if unit == "m" else 1.0 / MM)
        return T

    def rig_view(self) -> ViewSpec:
        c = self.rig.camera
        T = self.camera_pose("m")
        return ViewSpec(c.fx, c.fy, c.cx_px, c.cy_px, c.width, c.height, T[:3, :3], T[:3, 3])

    def rig_camera(self) -> PinholeCamera:
        """The rig camera (ideal pinhole) as a ``PinholeCamera``, translations in mm."""
        return camera_from_view(self.rig_view())

    def _renderer(self, width: int, height: int) -> mujoco.Renderer:
        key = (width, height)
        r = self._renderers.get(key)
        if r is None:
            if max(width, height) > self.max_frame_px:
                raise ValueError(f"frame {width}x{height} exceeds the offscreen buffer "
                                 f"({self.max_frame_px}); build SimRig(max_frame_px=...)")
            r = mujoco.Renderer(self.model, height=height, width=width)
            _release_gl_context()
            self._renderers[key] = r
        return r

    def render_pinhole(self, view: ViewSpec) -> U8:
        """One ideal pinhole render of ``view`` (no effects), uint8 (H, W, 3)."""
        m, d, cid = self.model, self.data, self._view_cam
        px, py = principal_pixel(view.cx, view.cy, view.width, view.height)
        m.cam_sensorsize[cid] = (view.width, view.height)
        m.cam_resolution[cid] = (view.width, view.height)
        m.cam_intrinsic[cid] = (view.fx, view.fy, px, py)
        d.cam_xpos[cid] = view.C_world_m
        d.cam_xmat[cid] = (np.asarray(view.R_world_cv) @ CV_FROM_MJ).reshape(9)
        r = self._renderer(view.width, view.height)
        r.update_scene(d, camera=cid)
        try:
            return r.render()
        finally:
            _release_gl_context()

    def render(self, camera: str | PinholeCamera = "rig_cam") -> U8:
        """A frame from the rig camera or from any ``PinholeCamera`` (mm), with the
        scene's effects; uint8 (H, W, 3) RGB, rows top-first."""
        if isinstance(camera, str) and camera != "rig_cam":
            raise ValueError(f"unknown camera {camera!r}; use 'rig_cam' or a PinholeCamera")
        fixed = view_from_camera(camera) if isinstance(camera, PinholeCamera) else None
        hooks = self.effects.by_hook
        if not any(hooks[h] for h in ("time_samples", "aperture_samples", "light_scale",
                                      "render_view", "process")):
            return self.render_pinhole(fixed if fixed is not None else self.rig_view())
        times: list[tuple[float, float]] = [(0.0, 1.0)]
        for e in hooks["time_samples"]:
            times = [(t0 + t1, w0 * w1) for t0, w0 in times for t1, w1 in e.time_samples()]
        duration = max([0.0] + [e.frame_duration_s() for e in hooks["frame_duration_s"]])
        t_start = self.time_s
        out_view = fixed if fixed is not None else self.rig_view()
        # The oversized canvas (distortion) is fixed by the output intrinsics and applied
        # alike to every sample view (aperture samples shift the principal point).
        canvas = out_view
        for e in hooks["render_view"]:
            canvas = e.render_view(canvas, self.max_frame_px)
        # Canvas pixels are an affine map of output pixels: p_canvas = a * p + b.
        a_x, a_y = canvas.fx / out_view.fx, canvas.fy / out_view.fy
        b_x, b_y = canvas.cx - a_x * out_view.cx, canvas.cy - a_y * out_view.cy
        acc: NDArray[np.float32] | None = None
        for dt, w_t in sorted(times):
            if dt > 0 and self.time_s < t_start + dt:
                self.step(t_start + dt - self.time_s)
            base = fixed if fixed is not None else self.rig_view()
            views: list[tuple[ViewSpec, float]] = [(base, 1.0)]
            for e in hooks["aperture_samples"]:
                views = e.aperture_samples(views)
            if hooks["light_scale"]:
                s = 1.0
                for e in hooks["light_scale"]:
                    s *= e.light_scale(self.time_s, self.rng)
                self.model.light_diffuse[:] = self._light_diffuse * s
                self.model.light_specular[:] = self._light_specular * s
            for view, w_v in views:
                rv = view
                if canvas is not out_view:
                    rv = replace(view, fx=a_x * view.fx, fy=a_y * view.fy,
                                 cx=a_x * view.cx + b_x, cy=a_y * view.cy + b_y,
                                 width=canvas.width, height=canvas.height)
                img = self.render_pinhole(rv).astype(np.float32) * np.float32(w_t * w_v)
                acc = img if acc is None else acc + img
        if hooks["light_scale"]:
            self.model.light_diffuse[:] = self._light_diffuse
            self.model.light_specular[:] = self._light_specular
        if duration > 0 and self.time_s < t_start + duration:
            self.step(t_start + duration - self.time_s)
        assert acc is not None
        frame: NDArray[np.float32] = np.asarray(acc, dtype=np.float32)
        for e in hooks["process"]:
            frame = e.process(frame, out_view, self.rng)
        return np.clip(np.rint(frame), 0, 255).astype(np.uint8)

    def close(self) -> None:
        for r in self._renderers.values():
            r.close()
        self._renderers.clear()

    def __enter__(self) -> SimRig:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
