"""The frozen, ordered plan of a scan: one :class:`Step` per image, the slabs, the
geometry that turns joint positions into camera poses, and ``estimate_duration``.

Frames and units
----------------
* Joints are SI (m for ``x``/``y``, rad for ``pan``/``tilt``/``turntable``), as the drivers
  take them; the calibration's pose columns are ``x_mm, y_mm, pan_rad, tilt_rad``.
* The calibration's reference frame ``ref`` is the camera's OpenCV frame at home
  (:mod:`lightslab.calibration`). The daemon's **world** frame, in mm: origin at the foot
  of the perpendicular from the home centre of projection to the turntable axis (the
  object centre), ``z`` along the turntable axis (its positive rotation sense), ``y``
  horizontal from the home camera towards the axis, ``x = y x z``. On the sim rig it is the
  simulation's world frame.
* Slab ``k`` is stored in the *object* frame of orientation ``k``: the world rotated by
  the turntable angle about ``z`` (as ``sim render-slab`` writes it), so slabs of
  different orientations are the object seen from four sides. The keystone maps depend
  only on the camera pose in the world, so maps repeat across orientations.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from lightslab.calibration import GantryGeometry, GantryNominal, LensModel, aim
from lightslab.drivers import JOINTS, RigDevices, SoftLimitError, joint_unit
from lightslab.lightfield import LightSlab, Quad

from ._recipe import Recipe

F64 = NDArray[np.float64]


def _rot_z(theta_rad: float) -> F64:
    c, s = math.cos(theta_rad), math.sin(theta_rad)
    T = np.eye(4)
    T[:2, :2] = [[c, -s], [s, c]]
    return T


@dataclass(frozen=True)
class ScanGeometry:
    """Gantry kinematics (calibrated or nominal) in the daemon's world frame (mm)."""

    gantry: GantryGeometry
    T_world_ref: F64
    source: str

    @classmethod
    def from_gantry(cls, gantry: GantryGeometry, source: str) -> ScanGeometry:
        d = np.asarray(gantry.turntable_dir, dtype=np.float64)
        d = d / np.linalg.norm(d)
        p = np.asarray(gantry.turntable_point_mm, dtype=np.float64)
        origin = p - (p @ d) * d  # foot of the perpendicular from the home COP (ref origin)
        ey = origin / np.linalg.norm(origin)
        ex = np.cross(ey, d)
        T_ref_world = np.eye(4)
        T_ref_world[:3, 0], T_ref_world[:3, 1], T_ref_world[:3, 2] = ex, ey, d
        T_ref_world[:3, 3] = origin
        return cls(gantry, np.linalg.inv(T_ref_world), source)

    @classmethod
    def nominal(cls, standoff_mm: float = 500.0) -> ScanGeometry:
        n = GantryNominal(turntable_point_mm=(0.0, 0.0, float(standoff_mm)))
        return cls.from_gantry(GantryGeometry.nominal(n), f"nominal (standoff {standoff_mm:g} mm)")

    @classmethod
    def load(cls, path: str | Path) -> ScanGeometry:
        return cls.from_gantry(GantryGeometry.load(path), str(path))

    def poses_array(self, joints: Mapping[str, float]) -> F64:
        return np.array([[joints.get("x", 0.0) * 1e3, joints.get("y", 0.0) * 1e3,
                          joints.get("pan", 0.0), joints.get("tilt", 0.0),
                          joints.get("turntable", 0.0)]])

    def T_world_cam(self, joints: Mapping[str, float]) -> F64:
        """Camera-to-world (OpenCV camera axes, mm) at SI joint positions."""
        return self.T_world_ref @ self.gantry.T_ref_cam(self.poses_array(joints))[0]

    def to_ref(self, p_world_mm: Sequence[float]) -> F64:
        return (np.linalg.inv(self.T_world_ref) @ np.r_[np.asarray(p_world_mm, float), 1.0])[:3]

    def carriage_point(self, x_mm: float, y_mm: float) -> F64:
        """World position (mm) of the home centre of projection moved by the carriage."""
        off = x_mm * self.gantry.x_axis + y_mm * self.gantry.y_axis
        return (self.T_world_ref @ np.r_[off, 1.0])[:3]

    def aim(self, x_mm: float, y_mm: float, target_world_mm: Sequence[float]) -> tuple[float, float]:
        """Pan, tilt (rad) that put ``target_world_mm`` on the optical axis from (x, y)."""
        return aim(self.gantry, x_mm, y_mm, self.to_ref(target_world_mm))

    def slab_world(self, recipe: Recipe) -> LightSlab:
        """The recipe's slab in the world frame: uv on the gantry plane over the uv travel,
        st through the object centre, parallel to the gantry plane."""
        s = recipe.slab
        (x0, x1), (y0, y1) = s.uv_x_mm, s.uv_y_mm
        uv = [self.carriage_point(x, y) for x, y in ((x0, y0), (x1, y0), (x1, y1), (x0, y1))]
        e_s = uv[1] - uv[0] if x1 > x0 else self.carriage_point(1, 0) - self.carriage_point(0, 0)
        e_t = uv[3] - uv[0] if y1 > y0 else self.carriage_point(0, 1) - self.carriage_point(0, 0)
        e_s, e_t = e_s / np.linalg.norm(e_s), e_t / np.linalg.norm(e_t)
        w, h = s.st_size_mm[0] / 2, s.st_size_mm[1] / 2
        c = s.st_centre_mm[0] * e_s + s.st_centre_mm[1] * e_t
        st = [c - w * e_s - h * e_t, c + w * e_s - h * e_t, c + w * e_s + h * e_t,
              c - w * e_s + h * e_t]
        if x1 == x0 or y1 == y0:  # a line or a point of camera positions: a nominal quad
            base = uv[0]
            uv = [base + a * e_s + b * e_t for a, b in ((-0.5, -0.5), (0.5, -0.5), (0.5, 0.5),
                                                        (-0.5, 0.5))]
        tex = [[0, 0], [1, 0], [1, 1], [0, 1]]
        h4 = [[*p, 1.0] for p in uv], [[*p, 1.0] for p in st]
        return LightSlab(uv=Quad(np.asarray(h4[0]), tex, name=f"{recipe.name} uv"),
                         st=Quad(np.asarray(h4[1]), tex, name=f"{recipe.name} st"),
                         uv_samples=recipe.uv_samples, st_samples=recipe.st_samples,
                         name=recipe.name)

    def slab_object(self, recipe: Recipe, turntable_deg: float) -> LightSlab:
        """The world slab expressed in the object frame of one orientation."""
        sw = self.slab_world(recipe)
        R = _rot_z(-math.radians(turntable_deg))
        label = f"{recipe.name} turntable {turntable_deg:g} deg"
        return LightSlab(uv=Quad(sw.uv.corners_xyzw @ R.T, sw.uv.tex, name=f"{label} uv"),
                         st=Quad(sw.st.corners_xyzw @ R.T, sw.st.tex, name=f"{label} st"),
                         uv_samples=sw.uv_samples, st_samples=sw.st_samples, name=label)


@dataclass(frozen=True)
class Step:
    """One image of the plan: orientation ``k`` (0-based), uv sample ``(iv, iu)`` and the
    commanded joint targets (SI)."""

    index: int
    k: int
    iv: int
    iu: int
    turntable_rad: float
    x_m: float
    y_m: float
    pan_rad: float
    tilt_rad: float

    def pose(self) -> dict[str, float]:
        return {"x": self.x_m, "y": self.y_m, "pan": self.pan_rad, "tilt": self.tilt_rad,
                "turntable": self.turntable_rad}

    def to_dict(self) -> dict[str, Any]:
        return dict(self.__dict__)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Step:
        return cls(**{k: d[k] for k in cls.__dataclass_fields__})


@dataclass(frozen=True)
class Plan:
    """The frozen, ordered steps of a scan and the slabs they fill."""

    steps: tuple[Step, ...]
    slabs: tuple[LightSlab, ...]

    def __len__(self) -> int:
        return len(self.steps)


def grid_order(nu: int, nv: int, n_orient: int, order: str) -> list[tuple[int, int, int]]:
    """``(k, iv, iu)`` in scan order. Serpentine: columns alternate direction row by row
    and rows alternate direction orientation by orientation, so consecutive images are
    neighbours and an orientation starts where the last one ended."""
    out: list[tuple[int, int, int]] = []
    row = 0
    for k in range(n_orient):
        rows = range(nv) if (order == "raster" or k % 2 == 0) else range(nv - 1, -1, -1)
        for iv in rows:
            cols = range(nu) if (order == "raster" or row % 2 == 0) else range(nu - 1, -1, -1)
            out.extend((k, iv, iu) for iu in cols)
            row += 1
    return out


def build_plan(recipe: Recipe, geometry: ScanGeometry) -> Plan:
    """Every step of ``recipe``: carriage at the uv sample, pan/tilt aimed per the
    recipe's policy (computed once per uv sample, reused for every orientation)."""
    nu, nv = recipe.uv_samples
    (x0, x1), (y0, y1) = recipe.slab.uv_x_mm, recipe.slab.uv_y_mm
    xs = np.linspace(x0, x1, nu) if nu > 1 else np.array([(x0 + x1) / 2])
    ys = np.linspace(y0, y1, nv) if nv > 1 else np.array([(y0 + y1) / 2])
    aims: dict[tuple[int, int], tuple[float, float]] = {}
    steps = []
    for i, (k, iv, iu) in enumerate(grid_order(nu, nv, len(recipe.turntable_deg), recipe.order)):
        if (iv, iu) not in aims:
            aims[(iv, iu)] = (geometry.aim(float(xs[iu]), float(ys[iv]), recipe.aim.target_mm)
                              if recipe.aim.policy == "object_centre" else (0.0, 0.0))
        pan, tilt = aims[(iv, iu)]
        steps.append(Step(i, k, iv, iu, math.radians(recipe.turntable_deg[k]),
                          float(xs[iu]) / 1e3, float(ys[iv]) / 1e3, pan, tilt))
    slabs = tuple(geometry.slab_object(recipe, a) for a in recipe.turntable_deg)
    return Plan(tuple(steps), slabs)


def check_soft_limits(plan: Plan, devices: RigDevices) -> None:
    """Every commanded target within its joint's soft limits, before anything moves."""
    for name in JOINTS:
        lo, hi = devices.joints[name].limits
        vals = np.array([s.pose()[name] for s in plan.steps])
        bad = np.flatnonzero(~np.isfinite(vals) | (vals < lo) | (vals > hi))
        if bad.size:
            s = plan.steps[int(bad[0])]
            raise SoftLimitError(
                name, "soft_limit",
                f"{devices.path}: step {s.index} (orientation {s.k + 1}, iv {s.iv}, iu {s.iu}) "
                f"wants {vals[bad[0]]:.6g} {joint_unit(name)}, outside [{lo:.6g}, {hi:.6g}] "
                f"({bad.size} step(s) out of range)")


# -- duration ------------------------------------------------------------------------------
def trapezoid_s(distance: float, v_max: float, a_max: float) -> float:
    """Duration of a rest-to-rest trapezoidal (or triangular) move."""
    d = abs(distance)
    if d == 0.0:
        return 0.0
    if d * a_max <= v_max * v_max:  # never reaches v_max
        return 2.0 * math.sqrt(d / a_max)
    return d / v_max + v_max / a_max


@dataclass(frozen=True)
class StepCosts:
    """Per-image costs (wall seconds unless said) that ``estimate_duration`` adds to the
    motion: device round trips around a move, the capture, reprojection and the store."""

    move_overhead_s: float = 0.02
    capture_overhead_s: float = 0.015
    reprojection_s: float = 0.01
    store_s: float = 0.01


def estimate_duration(plan: Plan, recipe: Recipe, devices: RigDevices, time_scale: float = 1.0,
                      costs: StepCosts | None = None, fps: float | None = None) -> dict[str, float]:
    """Predicted scan time from the trapezoidal motion profiles (the rig file's velocity
    and acceleration per joint; simulated time runs ``time_scale`` times faster on a sim
    rig), the dwell, the exposure and the frame interval, plus the per-image costs.
    Reprojection and the store overlap the next move (a worker pool), so each image costs
    the larger of the two. Returns seconds by part and ``total_s``."""
    c = costs or StepCosts()
    prof = {n: (devices.joints[n].velocity or 0.1, devices.joints[n].acceleration or 0.5)
            for n in JOINTS}
    cam = devices.config.camera
    fps = fps or (cam.fps if cam is not None and cam.fps else 30.0)
    prev = dict.fromkeys(JOINTS, 0.0)
    move = settle = capture = 0.0
    frame_wait_sim = 0.5 / fps + recipe.camera.exposure_s
    pipeline = 0.0
    for s in plan.steps:
        pose = s.pose()
        t = max(trapezoid_s(pose[n] - prev[n], *prof[n]) for n in JOINTS)
        prev = pose
        m = t / time_scale + c.move_overhead_s
        move += m
        settle += recipe.settle.dwell_s / time_scale
        cap = frame_wait_sim / time_scale + c.capture_overhead_s
        capture += cap
        work = (c.reprojection_s + c.store_s) / max(1, recipe.reprojection.workers)
        pipeline += max(0.0, work - m - cap)
    # home at the start and park at the end (from the last pose back to zero)
    park = max(trapezoid_s(prev[n], *prof[n]) for n in JOINTS) / time_scale
    total = move + settle + capture + pipeline + park + c.reprojection_s + c.store_s
    return {"move_s": move, "settle_s": settle, "capture_s": capture, "pipeline_s": pipeline,
            "park_s": park, "total_s": total}


def lens_for_rig(rig_cfg: Any, intrinsics_path: str | Path | None) -> LensModel:
    """The lens: an mrcal ``.cameramodel`` when given, else the rig file's pinhole camera."""
    if intrinsics_path is not None:
        return LensModel.from_cameramodel(intrinsics_path)
    c = rig_cfg.camera
    return LensModel.pinhole(c.fx, c.fy, c.cx_px, c.cy_px, c.width, c.height)
