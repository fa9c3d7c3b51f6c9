"""Gantry geometry: the joint solve, its observability checks, the pose planner.

Model (product of exponentials; all vectors in the **reference frame** ``ref`` = the
camera's OpenCV frame at the home pose x = y = pan = tilt = 0, millimetres):

``T_ref_cam(x, y, pan, tilt) = Trans(x_mm * x_axis + y_mm * y_axis)
                               @ Rot(pan_axis, pan_rad) @ Rot(tilt_axis, tilt_rad)``

``Rot(axis, angle)`` rotates about a *line* (unit direction, point on it) by the right-hand
rule. ``x_axis``/``y_axis`` are carriage displacements per commanded mm (direction times
scale). Pan rides on the carriage and tilt on pan; both lines are given at the home pose,
so their offsets from the centre of projection (the origin) are what a misaligned head
has. Objects on the turntable move by ``Rot(turntable_axis, turntable_rad)``; the board's
pose at turntable 0 is ``T_ref_board0``.

Gauge: fixing ``ref`` to the home camera frame fixes all seven similarity freedoms
(the board's metric square size fixes scale), and the joint zeros are those of the
encoders, so there are no zero-offset parameters.

**Gantry frame** (what slabs and the daemon use): origin at the centre of projection at
home, x along the x axis, z normal to the plane of the two linear axes on the side the
home camera looks at, y = z × x (in the plane of the axes). ``T_gantry_cam(poses)`` is
then the ``T_world_cam`` that :func:`lightslab.calibration.build_keystone_map` takes for a
slab given in the gantry frame.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import yaml
from scipy.optimize import least_squares

from lightslab.lightfield import F64, LightslabError, load_yaml_model

from ._board import BoardSpec
from ._gantryfile import GantryFile
from ._lens import LensModel

#: Column order of a pose array: commanded joint values.
POSE_COLUMNS = ("x_mm", "y_mm", "pan_rad", "tilt_rad", "turntable_rad")

#: Minimum spread of each joint in a calibration set (refused below, with advice).
MIN_SPREAD = {
    "x_mm": 100.0,
    "y_mm": 60.0,
    "pan_rad": np.deg2rad(10.0),
    "tilt_rad": np.deg2rad(8.0),
    "turntable_rad": np.deg2rad(20.0),
}

ADVICE = {
    "x_axis": "add poses spread along x (at least a third of the travel, several positions)",
    "y_axis": "add poses spread along y (at least a third of the travel, several positions)",
    "pan": "add pan rotations (at least +-10 degrees, at several x/y positions, board in view)",
    "tilt": "add tilt rotations (at least +-8 degrees, at several x/y positions, board in view)",
    "turntable": "add turntable angles spanning at least 20-30 degrees with the board in view",
    "board": "add views of the board from more directions",
}


#: Largest angle (rad) between the optical axis and the target that :func:`aim` returns.
AIM_TOLERANCE = 1e-6


class GantryCalibrationError(LightslabError, ValueError):
    """A pose set that cannot calibrate the gantry; the message says what to add."""


def rot_line(direction: F64, point: F64, angle_rad: F64) -> F64:
    """(N, 4, 4) rotations by ``angle_rad`` (N,) about the line (unit ``direction``,
    ``point``), right-hand rule."""
    a = np.asarray(angle_rad, dtype=np.float64).reshape(-1)
    k = direction / np.linalg.norm(direction)
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0.0]])
    s, c = np.sin(a)[:, None, None], np.cos(a)[:, None, None]
    R = np.eye(3)[None] + s * K[None] + (1 - c) * (K @ K)[None]
    T = np.zeros((a.size, 4, 4))
    T[:, :3, :3] = R
    T[:, :3, 3] = point - R @ point
    T[:, 3, 3] = 1.0
    return T


def _tangent_basis(n: F64) -> tuple[F64, F64]:
    n = n / np.linalg.norm(n)
    helper = np.array([1.0, 0, 0]) if abs(n[0]) < 0.9 else np.array([0, 1.0, 0])
    b1 = np.cross(n, helper)
    b1 /= np.linalg.norm(b1)
    return b1, np.cross(n, b1)


@dataclass(frozen=True)
class GantryNominal:
    """Design values (reference frame, mm): the solve's seed and the planner's model.
    Defaults are the sim rig's: x along camera x, y up (-y_cam), pan about up, tilt about
    camera x, turntable axis vertical through the object 500 mm ahead."""

    x_dir: tuple[float, float, float] = (1.0, 0.0, 0.0)
    y_dir: tuple[float, float, float] = (0.0, -1.0, 0.0)
    pan_dir: tuple[float, float, float] = (0.0, -1.0, 0.0)
    tilt_dir: tuple[float, float, float] = (1.0, 0.0, 0.0)
    turntable_dir: tuple[float, float, float] = (0.0, -1.0, 0.0)
    turntable_point_mm: tuple[float, float, float] = (0.0, 0.0, 500.0)


@dataclass
class GantryGeometry:
    """Calibrated (or true, in simulation) gantry geometry; see the module docstring."""

    x_axis: F64
    y_axis: F64
    pan_dir: F64
    pan_point_mm: F64
    tilt_dir: F64
    tilt_point_mm: F64
    turntable_dir: F64
    turntable_point_mm: F64
    T_ref_board0: F64 = field(default_factory=lambda: np.eye(4))
    sigma: dict[str, float] = field(default_factory=dict)
    rms_px: float = float("nan")
    n_captures: int = 0
    notes: list[str] = field(default_factory=list)

    def __post_init__(self) -> None:
        for name in ("pan_dir", "tilt_dir", "turntable_dir"):
            v = np.asarray(getattr(self, name), dtype=np.float64)
            setattr(self, name, v / np.linalg.norm(v))
        for name in ("x_axis", "y_axis", "pan_point_mm", "tilt_point_mm", "turntable_point_mm"):
            setattr(self, name, np.asarray(getattr(self, name), dtype=np.float64))
        self.T_ref_board0 = np.asarray(self.T_ref_board0, dtype=np.float64)

    # -- kinematics -----------------------------------------------------------------------
    def T_ref_cam(self, poses: F64) -> F64:
        """(N, 4, 4) camera poses relative to the home camera (the reference frame: the
        camera's OpenCV frame at x = y = pan = tilt = 0, mm) for (N, 5) ``poses`` of
        ``x_mm, y_mm, pan_rad, tilt_rad, turntable_rad``."""
        P = np.atleast_2d(np.asarray(poses, dtype=np.float64))
        T = rot_line(self.pan_dir, self.pan_point_mm, P[:, 2]) @ rot_line(
            self.tilt_dir, self.tilt_point_mm, P[:, 3]
        )
        T[:, :3, 3] += P[:, 0:1] * self.x_axis + P[:, 1:2] * self.y_axis
        return T

    def T_ref_turntable(self, turntable_rad: F64) -> F64:
        """(N, 4, 4) motion of turntable-borne objects at the given angles."""
        return rot_line(self.turntable_dir, self.turntable_point_mm, turntable_rad)

    def T_cam_board(self, poses: F64) -> F64:
        """(N, 4, 4) board poses seen from the camera (board on the turntable)."""
        P = np.atleast_2d(np.asarray(poses, dtype=np.float64))
        return np.linalg.inv(self.T_ref_cam(P)) @ self.T_ref_turntable(P[:, 4]) @ self.T_ref_board0

    @property
    def T_gantry_ref(self) -> F64:
        """The gantry frame (module docstring) from the reference frame."""
        ex = self.x_axis / np.linalg.norm(self.x_axis)
        ez = np.cross(self.x_axis, self.y_axis)
        ez /= np.linalg.norm(ez)
        if ez[2] < 0:  # the side the home camera looks at
            ez = -ez
        ey = np.cross(ez, ex)
        T = np.eye(4)
        T[:3, :3] = np.stack([ex, ey, ez])  # rows: gantry axes in ref
        return T

    def T_gantry_cam(self, poses: F64) -> F64:
        """(N, 4, 4) ``T_world_cam`` with the gantry frame as the world (for slabs)."""
        return self.T_gantry_ref[None] @ self.T_ref_cam(poses)

    # -- derived figures ------------------------------------------------------------------
    def report(self) -> dict[str, float]:
        """Human figures: scales, axis angles, offsets of the axes from the centre of
        projection (perpendicular distance from the origin to each line)."""

        def dist(d: F64, p: F64) -> float:
            return float(np.linalg.norm(p - (p @ d) * d))

        def ang(a: F64, b: F64) -> float:
            return float(
                np.degrees(
                    np.arccos(np.clip(abs(a @ b) / np.linalg.norm(a) / np.linalg.norm(b), -1, 1))
                )
            )

        return {
            "x_scale": float(np.linalg.norm(self.x_axis)),
            "y_scale": float(np.linalg.norm(self.y_axis)),
            "xy_angle_deg": ang(self.x_axis, self.y_axis),
            "pan_offset_mm": dist(self.pan_dir, self.pan_point_mm),
            "tilt_offset_mm": dist(self.tilt_dir, self.tilt_point_mm),
            "pan_tilt_angle_deg": ang(self.pan_dir, self.tilt_dir),
            "rms_px": self.rms_px,
        }

    # -- files ----------------------------------------------------------------------------
    def to_yaml_dict(self) -> dict[str, Any]:
        def v(a: F64) -> list[float]:
            return [float(x) for x in np.asarray(a).ravel()]

        return {
            "frame": "ref = camera OpenCV frame at home (x=y=pan=tilt=0); mm, rad",
            "x_axis_per_mm": v(self.x_axis),
            "y_axis_per_mm": v(self.y_axis),
            "pan_axis": {"direction": v(self.pan_dir), "point_mm": v(self.pan_point_mm)},
            "tilt_axis": {"direction": v(self.tilt_dir), "point_mm": v(self.tilt_point_mm)},
            "turntable_axis": {
                "direction": v(self.turntable_dir),
                "point_mm": v(self.turntable_point_mm),
            },
            "T_ref_board0": [v(r) for r in self.T_ref_board0],
            "T_gantry_ref": [v(r) for r in self.T_gantry_ref],
            "sigma": {k: float(s) for k, s in self.sigma.items()},
            "rms_px": float(self.rms_px),
            "n_captures": int(self.n_captures),
            "report": self.report(),
            "notes": list(self.notes),
        }

    def save(self, path: str | Path) -> Path:
        p = Path(path)
        p.write_text(yaml.safe_dump(self.to_yaml_dict(), sort_keys=False))
        return p

    @classmethod
    def load(cls, path: str | Path) -> GantryGeometry:
        """Read ``gantry.yaml`` (:mod:`._gantryfile`); problems name ``file:line:column``."""
        p = Path(path)
        if not p.is_file():
            raise GantryCalibrationError(f"{p}: no such gantry file")
        f = load_yaml_model(p, GantryFile, error=GantryCalibrationError)
        return cls(
            x_axis=np.array(f.x_axis_per_mm),
            y_axis=np.array(f.y_axis_per_mm),
            pan_dir=np.array(f.pan_axis.direction),
            pan_point_mm=np.array(f.pan_axis.point_mm),
            tilt_dir=np.array(f.tilt_axis.direction),
            tilt_point_mm=np.array(f.tilt_axis.point_mm),
            turntable_dir=np.array(f.turntable_axis.direction),
            turntable_point_mm=np.array(f.turntable_axis.point_mm),
            T_ref_board0=np.array(f.T_ref_board0) if f.T_ref_board0 is not None else np.eye(4),
            sigma=dict(f.sigma),
            rms_px=f.rms_px,
            n_captures=f.n_captures,
            notes=list(f.notes),
        )

    @classmethod
    def nominal(cls, nominal: GantryNominal | None = None) -> GantryGeometry:
        n = nominal or GantryNominal()
        return cls(
            x_axis=np.array(n.x_dir, dtype=np.float64),
            y_axis=np.array(n.y_dir, dtype=np.float64),
            pan_dir=np.array(n.pan_dir, dtype=np.float64),
            pan_point_mm=np.zeros(3),
            tilt_dir=np.array(n.tilt_dir, dtype=np.float64),
            tilt_point_mm=np.zeros(3),
            turntable_dir=np.array(n.turntable_dir, dtype=np.float64),
            turntable_point_mm=np.array(n.turntable_point_mm, dtype=np.float64),
        )


@dataclass
class GantryObservation:
    """Board corners seen at one commanded pose: ``grid`` is mrcal's (Ny, Nx, 3)."""

    pose: F64  # (5,) x_mm, y_mm, pan_rad, tilt_rad, turntable_rad
    grid: F64
    source: str = "<capture>"


# -- parameter packing -----------------------------------------------------------------------

_GROUPS = (
    ("x_axis", 3),
    ("y_axis", 3),
    ("pan_dir", 2),
    ("pan_point", 2),
    ("tilt_dir", 2),
    ("tilt_point", 2),
    ("turntable_dir", 2),
    ("turntable_point", 2),
    ("board", 6),
)


class _Packer:
    def __init__(self, seed: GantryGeometry, fit_turntable: bool) -> None:
        self.seed = seed
        self.fit_turntable = fit_turntable
        self.bases = {
            name: _tangent_basis(getattr(seed, f"{name}_dir"))
            for name in ("pan", "tilt", "turntable")
        }
        self.groups = [g for g in _GROUPS if fit_turntable or not g[0].startswith("turntable")]
        self.slices: dict[str, slice] = {}
        i = 0
        for name, n in self.groups:
            self.slices[name] = slice(i, i + n)
            i += n
        self.n = i
        rt, _ = cv2.Rodrigues(seed.T_ref_board0[:3, :3])
        self.board_r0 = rt.ravel()

    def x0(self) -> F64:
        x = np.zeros(self.n)
        x[self.slices["x_axis"]] = self.seed.x_axis
        x[self.slices["y_axis"]] = self.seed.y_axis
        for name in ("pan", "tilt", "turntable"):
            if f"{name}_point" not in self.slices:
                continue
            b1, b2 = self.bases[name]
            p = getattr(self.seed, f"{name}_point_mm")
            x[self.slices[f"{name}_point"]] = [p @ b1, p @ b2]
        x[self.slices["board"]] = np.concatenate([self.board_r0, self.seed.T_ref_board0[:3, 3]])
        return x

    def unpack(self, x: F64) -> GantryGeometry:
        vals: dict[str, Any] = {}
        for name in ("pan", "tilt", "turntable"):
            n0 = getattr(self.seed, f"{name}_dir")
            p0 = getattr(self.seed, f"{name}_point_mm")
            if f"{name}_dir" not in self.slices:
                vals[f"{name}_dir"], vals[f"{name}_point_mm"] = n0, p0
                continue
            b1, b2 = self.bases[name]
            a = x[self.slices[f"{name}_dir"]]
            u = x[self.slices[f"{name}_point"]]
            d = n0 + a[0] * b1 + a[1] * b2
            vals[f"{name}_dir"] = d / np.linalg.norm(d)
            # point in the plane through the seed point's foot, perpendicular to the seed dir
            foot = p0 - (p0 @ b1) * b1 - (p0 @ b2) * b2
            vals[f"{name}_point_mm"] = foot + u[0] * b1 + u[1] * b2
        bx = x[self.slices["board"]]
        T = np.eye(4)
        T[:3, :3] = cv2.Rodrigues(bx[:3])[0]
        T[:3, 3] = bx[3:]
        return GantryGeometry(
            x_axis=x[self.slices["x_axis"]].copy(),
            y_axis=x[self.slices["y_axis"]].copy(),
            T_ref_board0=T,
            **vals,
        )


def _residuals(
    geom: GantryGeometry, poses: F64, P_board: F64, obs_xy: F64, mask: F64, lens: LensModel
) -> F64:
    T = geom.T_cam_board(poses)  # (N,4,4)
    p = np.einsum("nij,kj->nki", T[:, :3, :3], P_board) + T[:, None, :3, 3]
    q = lens.project(p)
    r = (q - obs_xy) * mask[..., None]
    return np.nan_to_num(r, nan=0.0, posinf=0.0, neginf=0.0).ravel()


# -- seeding -----------------------------------------------------------------------------------


def _pnp(lens: LensModel, P: F64, q: F64) -> F64 | None:
    v = lens.unproject(q)
    n = (v[:, :2] / v[:, 2:3]).astype(np.float64)
    ok, r, t = cv2.solvePnP(P.astype(np.float64), n, np.eye(3), None, flags=cv2.SOLVEPNP_SQPNP)
    if not ok:
        return None
    ok, r, t = cv2.solvePnP(P, n, np.eye(3), None, r, t, True, cv2.SOLVEPNP_ITERATIVE)
    T = np.eye(4)
    T[:3, :3] = cv2.Rodrigues(r)[0]
    T[:3, 3] = t.ravel()
    return T


def _seed(
    obs: Sequence[GantryObservation],
    spec: BoardSpec,
    lens: LensModel,
    nominal: GantryNominal,
    fit_turntable: bool,
) -> GantryGeometry:
    P = spec.corner_points_mm().reshape(-1, 3)
    poses = np.stack([o.pose for o in obs])
    T_cb: list[F64 | None] = []
    for o in obs:
        m = o.grid[..., 2].ravel() > 0
        T_cb.append(_pnp(lens, P[m], o.grid[..., :2].reshape(-1, 2)[m]) if m.sum() >= 6 else None)
    scale = np.array([1e-3, 1e-3, 1.0, 1.0, 1.0])
    order = np.argsort(np.abs(poses * scale).sum(axis=1))
    h = next(i for i in order if T_cb[i] is not None)
    same_tt = [
        i for i in range(len(obs)) if T_cb[i] is not None and abs(poses[i, 4] - poses[h, 4]) < 1e-9
    ]
    T_cam_board_h = T_cb[h]
    assert T_cam_board_h is not None
    geom = GantryGeometry.nominal(nominal)
    # Rotation part: fit pan/tilt directions to the PnP rotations (both sign choices).
    T_camh_cam = {i: T_cam_board_h @ np.linalg.inv(T_cb[i]) for i in same_tt}  # type: ignore[arg-type]
    R_meas = np.stack([T_camh_cam[i][:3, :3] for i in same_tt])
    pp = poses[same_tt]

    def rot_resid(a: F64, sp: float, st: float) -> F64:
        dp = (
            sp * np.array(nominal.pan_dir)
            + a[0] * _tangent_basis(np.array(nominal.pan_dir))[0]
            + a[1] * _tangent_basis(np.array(nominal.pan_dir))[1]
        )
        dt = (
            st * np.array(nominal.tilt_dir)
            + a[2] * _tangent_basis(np.array(nominal.tilt_dir))[0]
            + a[3] * _tangent_basis(np.array(nominal.tilt_dir))[1]
        )
        R = (
            rot_line(dp, np.zeros(3), pp[:, 2])[:, :3, :3]
            @ rot_line(dt, np.zeros(3), pp[:, 3])[:, :3, :3]
        )
        return (R - R_meas).ravel()

    best = None
    for sp in (1.0, -1.0):
        for st in (1.0, -1.0):
            sol = least_squares(rot_resid, np.zeros(4), args=(sp, st))
            if best is None or sol.cost < best[0]:
                best = (sol.cost, sol.x, sp, st)
    assert best is not None
    _, a, sp, st = best
    bp = _tangent_basis(np.array(nominal.pan_dir))
    bt = _tangent_basis(np.array(nominal.tilt_dir))
    geom.pan_dir = sp * np.array(nominal.pan_dir) + a[0] * bp[0] + a[1] * bp[1]
    geom.pan_dir /= np.linalg.norm(geom.pan_dir)
    geom.tilt_dir = st * np.array(nominal.tilt_dir) + a[2] * bt[0] + a[3] * bt[1]
    geom.tilt_dir /= np.linalg.norm(geom.tilt_dir)
    # Linear axes: regress camera centres on (x, y) (head offsets are second order).
    C = np.stack([T_camh_cam[i][:3, 3] for i in same_tt])
    A = np.column_stack([pp[:, 0], pp[:, 1], np.ones(len(pp))])
    coef, *_ = np.linalg.lstsq(A, C, rcond=None)
    geom.x_axis, geom.y_axis = coef[0], coef[1]
    # Board pose at the home-most capture, then the turntable axis from the others.
    T_ref_board_h = geom.T_ref_cam(poses[h : h + 1])[0] @ T_cam_board_h
    if fit_turntable:
        rows, rhs, dirs = [], [], []
        for i in range(len(obs)):
            Ti = T_cb[i]
            dth = poses[i, 4] - poses[h, 4]
            if Ti is None or abs(dth) < np.deg2rad(3):
                continue
            T_ref_board_i = geom.T_ref_cam(poses[i : i + 1])[0] @ Ti
            Trel = T_ref_board_i @ np.linalg.inv(T_ref_board_h)
            rv = cv2.Rodrigues(Trel[:3, :3])[0].ravel()
            dirs.append(rv / dth)
            rows.append(np.eye(3) - Trel[:3, :3])
            rhs.append(Trel[:3, 3])
        if dirs:
            d = np.mean(dirs, axis=0)
            geom.turntable_dir = d / np.linalg.norm(d)
            q, *_ = np.linalg.lstsq(np.concatenate(rows), np.concatenate(rhs), rcond=None)
            geom.turntable_point_mm = q
    geom.T_ref_board0 = (
        np.linalg.inv(geom.T_ref_turntable(np.array([poses[h, 4]]))[0]) @ T_ref_board_h
    )
    return geom


# -- the solve --------------------------------------------------------------------------------


def check_pose_spread(poses: F64, fit_turntable: bool = True) -> list[str]:
    """Problems (each with what to add) of a pose set before any solve; empty when fine."""
    P = np.atleast_2d(poses)
    problems = []
    names = {
        "x_mm": "x",
        "y_mm": "y",
        "pan_rad": "pan",
        "tilt_rad": "tilt",
        "turntable_rad": "turntable",
    }
    for k, col in enumerate(POSE_COLUMNS):
        if col == "turntable_rad" and not fit_turntable:
            continue
        spread = float(np.ptp(P[:, k]))
        n_distinct = len(np.unique(np.round(P[:, k], 6)))
        need = MIN_SPREAD[col]
        unit = "mm" if col.endswith("mm") else "deg"
        conv = 1.0 if unit == "mm" else np.degrees(1.0)
        if spread < need or n_distinct < 3:
            adv = ADVICE["x_axis" if col == "x_mm" else "y_axis" if col == "y_mm" else names[col]]
            problems.append(
                f"{names[col]} varies by only {spread * conv:.3g} {unit} over {n_distinct} values "
                f"(need {need * conv:.3g} {unit}, 3+ values): {adv}"
            )
    if len(P) < 8:
        problems.append(
            f"only {len(P)} captures; use 20 or more (plan_gantry_poses proposes a set)"
        )
    return problems


def solve_gantry(
    observations: Sequence[GantryObservation],
    spec: BoardSpec,
    lens: LensModel,
    *,
    nominal: GantryNominal | None = None,
    fit_turntable: bool | None = None,
    max_sigma: dict[str, float] | None = None,
    verbose: bool = False,
) -> GantryGeometry:
    """Jointly solve the gantry geometry and the board pose from board observations.

    ``fit_turntable=None`` fits the turntable axis when the turntable moved. Refuses
    (:class:`GantryCalibrationError`, saying what to add) degenerate sets: a joint that
    does not move enough, rank-deficient Jacobians, or solved sigmas above ``max_sigma``
    (defaults: axis points 0.5 mm, axis directions 0.05 deg, linear axes 5e-4 per mm, i.e.
    0.5 mm over a metre of travel, at the measured noise).
    """
    obs = [o for o in observations if (o.grid[..., 2] > 0).sum() >= 6]
    if len(obs) < 3:
        raise GantryCalibrationError(
            f"{len(obs)} captures with a usable board; need 20 or more (plan_gantry_poses)"
        )
    poses = np.stack([np.asarray(o.pose, dtype=np.float64) for o in obs])
    if fit_turntable is None:
        fit_turntable = float(np.ptp(poses[:, 4])) > 1e-9
    problems = check_pose_spread(poses, fit_turntable)
    if problems:
        raise GantryCalibrationError("degenerate gantry pose set: " + "; ".join(problems))
    nominal = nominal or GantryNominal()
    seed = _seed(obs, spec, lens, nominal, fit_turntable)
    packer = _Packer(seed, fit_turntable)
    P = spec.corner_points_mm().reshape(-1, 3)
    obs_xy = np.stack([o.grid[..., :2].reshape(-1, 2) for o in obs])
    mask = np.stack([(o.grid[..., 2].reshape(-1) > 0).astype(np.float64) for o in obs])

    def fun(x: F64) -> F64:
        return _residuals(packer.unpack(x), poses, P, obs_xy, mask, lens)

    t0 = time.perf_counter()
    x0 = packer.x0()
    # MINPACK's LM (QR of the 2-point Jacobian) is ~10x faster here than trf's SVD; the
    # PnP seed is close, so plain L2 converges, then outliers are cut and it is re-solved.
    sol = least_squares(fun, x0, x_scale="jac", method="lm", max_nfev=4000)
    # Outlier pass: weight out corners beyond 5x the robust rms, then a plain L2 solve.
    r = sol.fun.reshape(len(obs), -1, 2)
    rn = np.linalg.norm(r, axis=-1)
    med = np.median(rn[mask > 0]) if (mask > 0).any() else 0.0
    out = (rn > max(5 * 1.4826 * med, 0.5)) & (mask > 0)
    mask[out] = 0.0
    if out.any():
        sol = least_squares(fun, sol.x, x_scale="jac", method="lm", max_nfev=4000)
    solve_s = time.perf_counter() - t0
    geom = packer.unpack(sol.x)
    m_used = int(mask.sum()) * 2
    rms = float(np.sqrt(np.sum(sol.fun**2) / max(m_used, 1)))
    J = sol.jac
    # Observability: singular values of the column-normalised Jacobian.
    col = np.linalg.norm(J, axis=0)
    if (col == 0).any():
        dead = [name for name, s in packer.slices.items() if (col[s] == 0).any()]
        raise GantryCalibrationError(
            "unobservable parameters "
            + ", ".join(dead)
            + ": "
            + "; ".join(ADVICE[_advice_key(d)] for d in dead)
        )
    Jn = J / col
    _, sv, vt = np.linalg.svd(Jn, full_matrices=False)
    rel = sv / sv[0]
    dof = max(m_used - packer.n, 1)
    sigma2 = float(np.sum(sol.fun**2) / dof)
    try:
        cov = np.linalg.inv(J.T @ J) * sigma2
    except np.linalg.LinAlgError:
        cov = np.full((packer.n, packer.n), np.inf)
    if rel[-1] < 1e-7:
        weak = vt[-1] ** 2
        contrib = {name: float(weak[s].sum()) for name, s in packer.slices.items()}
        worst = sorted(contrib, key=lambda k: -contrib[k])[:2]
        raise GantryCalibrationError(
            f"ill-conditioned gantry solve (smallest relative singular value {rel[-1]:.2g}); "
            "the weakest direction involves "
            + ", ".join(worst)
            + ": "
            + "; ".join(ADVICE[_advice_key(w)] for w in worst)
        )
    sig = _sigmas(packer, sol.x, cov)
    geom.sigma = sig
    geom.rms_px = rms
    geom.n_captures = len(obs)
    geom.notes.append(
        f"solve {solve_s:.2f} s, {int(out.sum())} corner outliers, "
        f"smallest relative singular value {rel[-1]:.3g}"
    )
    if not fit_turntable:
        geom.notes.append("turntable axis not calibrated (the turntable never moved): seed values")
    limits = {"pan_point_mm": 0.5, "tilt_point_mm": 0.5, "pan_dir_deg": 0.05, "tilt_dir_deg": 0.05,
              # carriage positions nearly on one line leave x/y unseparated: camera poses
              # tens of mm off while every other sigma looks fine
              "x_axis_per_mm": 5e-4, "y_axis_per_mm": 5e-4}
    if max_sigma:
        limits.update(max_sigma)
    bad = [k for k, lim in limits.items() if sig.get(k, 0.0) > lim]
    if bad:
        raise GantryCalibrationError(
            "gantry geometry poorly determined: "
            + ", ".join(f"{k} sigma {sig[k]:.3g} > {limits[k]:g}" for k in bad)
            + ": "
            + "; ".join(sorted({ADVICE[_advice_key(k)] for k in bad}))
        )
    if verbose:
        print(geom.notes[-1])
    return geom


def _advice_key(name: str) -> str:
    for key in ("x_axis", "y_axis", "pan", "tilt", "turntable", "board"):
        if name.startswith(key):
            return key
    return "board"


def _sigmas(packer: _Packer, x: F64, cov: F64) -> dict[str, float]:
    """1-sigma of the physical quantities: axis points (mm, max over the 2 in-plane
    coordinates), axis directions (deg), linear axes (per-mm scale and direction, deg)."""
    out: dict[str, float] = {}
    for name in ("pan", "tilt", "turntable"):
        if f"{name}_dir" not in packer.slices:
            continue
        sd = packer.slices[f"{name}_dir"]
        sp = packer.slices[f"{name}_point"]
        out[f"{name}_dir_deg"] = float(np.degrees(np.sqrt(np.max(np.diag(cov)[sd]))))
        out[f"{name}_point_mm"] = float(np.sqrt(np.max(np.diag(cov)[sp])))
    for name in ("x_axis", "y_axis"):
        s = packer.slices[name]
        v = x[s]
        out[f"{name}_per_mm"] = float(np.sqrt(np.max(np.diag(cov)[s])))
        out[f"{name}_dir_deg"] = float(np.degrees(out[f"{name}_per_mm"] / np.linalg.norm(v)))
    return out


# -- planning ---------------------------------------------------------------------------------


@dataclass
class GantryPlan:
    """A proposed calibration pose set and its predicted conditioning."""

    poses: F64  # (N, 5) x_mm, y_mm, pan_rad, tilt_rad, turntable_rad
    predicted_sigma: dict[str, float]
    smallest_relative_sv: float


def aim(geom: GantryGeometry, x_mm: float, y_mm: float, target_ref: F64) -> tuple[float, float]:
    """Pan and tilt (rad) that point the optical axis at ``target_ref`` from (x, y)."""

    def f(a: F64) -> F64:
        T = geom.T_ref_cam(np.array([[x_mm, y_mm, a[0], a[1], 0.0]]))[0]
        d = target_ref - T[:3, 3]
        d /= np.linalg.norm(d)
        return np.cross(T[:3, 2], d)[:3]

    sol = least_squares(f, np.zeros(2), bounds=([-1.5, -1.2], [1.5, 1.2]))
    # The cross product also vanishes with the camera facing *away* from the target, and a
    # target beyond the pan/tilt bounds leaves a residual: both are refused, never returned.
    T = geom.T_ref_cam(np.array([[x_mm, y_mm, sol.x[0], sol.x[1], 0.0]]))[0]
    d = np.asarray(target_ref, dtype=np.float64) - T[:3, 3]
    dist = float(np.linalg.norm(d))
    cos = float(T[:3, 2] @ d) / dist if dist > 0 else 0.0
    miss = float(np.linalg.norm(np.cross(T[:3, 2], d)))
    if not (cos > 0 and miss <= AIM_TOLERANCE * dist):
        why = "behind the camera" if cos <= 0 else f"missed by {miss:.3g} mm"
        raise GantryCalibrationError(
            f"cannot aim at {np.round(target_ref, 3).tolist()} from x={x_mm:g} mm, y={y_mm:g} mm: "
            f"out of reach of pan +-1.5 rad and tilt +-1.2 rad (best pose: {why})"
        )
    return float(sol.x[0]), float(sol.x[1])


def nominal_with_board(spec: BoardSpec, nominal: GantryNominal) -> GantryGeometry:
    """The nominal geometry with the board facing the home camera, centred on the
    turntable axis (where the planners assume it stands)."""
    geom = GantryGeometry.nominal(nominal)
    w, h = spec.size_mm
    T_b = np.eye(4)
    T_b[:3, 3] = np.array(nominal.turntable_point_mm) - np.array([w / 2, h / 2, 0.0])
    geom.T_ref_board0 = T_b
    return geom


def plan_gantry_poses(
    spec: BoardSpec,
    lens: LensModel,
    *,
    x_travel_mm: tuple[float, float] = (-500.0, 500.0),
    y_travel_mm: tuple[float, float] = (-250.0, 250.0),
    turntable_deg: Sequence[float] = (-30.0, -15.0, 0.0, 15.0, 30.0),
    jitter_deg: float = 8.0,
    n_poses: int = 40,
    nominal: GantryNominal | None = None,
    noise_px: float = 0.1,
    min_visible: float = 0.8,
    max_obliquity_deg: float = 50.0,
    seed: int = 0,
) -> GantryPlan:
    """Propose ``n_poses`` gantry poses that calibrate well: a grid over the x/y travel
    (corners included), pan/tilt aimed at the board plus independent ``jitter_deg`` so
    rotation and translation decouple, turntable angles cycled, each pose keeping
    ``min_visible`` of the board corners in view of the nominal camera and the board within
    ``max_obliquity_deg`` of facing it (markers stay decodable). The predicted
    sigmas assume ``noise_px`` corner noise and the nominal geometry."""
    nominal = nominal or GantryNominal()
    geom = nominal_with_board(spec, nominal)
    target = np.array(nominal.turntable_point_mm)
    rng = np.random.default_rng(seed)
    g = max(2, int(np.ceil(np.sqrt(n_poses / 2))))
    xs = np.linspace(*x_travel_mm, g + 1)
    ys = np.linspace(*y_travel_mm, max(2, g))
    grid = [(x, y) for y in ys for x in xs]
    poses: list[F64] = []
    P = spec.corner_points_mm().reshape(-1, 3)
    W, H = lens.imagersize
    cos_max = np.cos(np.deg2rad(max_obliquity_deg))
    for k in range(n_poses):
        for attempt in range(60):
            # grid position first; later attempts move off-grid, and the turntable angle
            # advances on every attempt so an edge-on board gets another angle
            if attempt < 20:
                x, y = grid[k % len(grid)]
            else:
                x, y = rng.uniform(*x_travel_mm), rng.uniform(*y_travel_mm)
            pan0, tilt0 = aim(geom, x, y, target)
            pan = pan0 + np.deg2rad(rng.uniform(-jitter_deg, jitter_deg))
            tilt = tilt0 + np.deg2rad(rng.uniform(-jitter_deg, jitter_deg))
            tt = np.deg2rad(turntable_deg[(k + attempt) % len(turntable_deg)])
            pose = np.array([x, y, pan, tilt, tt])
            T = geom.T_cam_board(pose[None])[0]
            p = P @ T[:3, :3].T + T[:3, 3]
            q = lens.project(p)
            vis = (
                (p[:, 2] > 0)
                & (q[:, 0] > 3)
                & (q[:, 0] < W - 4)
                & (q[:, 1] > 3)
                & (q[:, 1] < H - 4)
            )
            # obliquity: board normal against the line of sight to the board centre
            centre = (
                T[:3, :3] @ np.array([spec.size_mm[0] / 2, spec.size_mm[1] / 2, 0.0]) + T[:3, 3]
            )
            cos_view = abs(T[:3, 2] @ centre) / np.linalg.norm(centre)
            if vis.mean() >= min_visible and cos_view >= cos_max:
                poses.append(pose)
                break
    if len(poses) < n_poses:
        raise GantryCalibrationError(
            f"could only place {len(poses)} of {n_poses} poses with the board in view; move the "
            "board closer to the turntable axis or widen the pan/tilt jitter"
        )
    arr = np.stack(poses)
    sig, rel = predict_conditioning(geom, arr, spec, lens, noise_px)
    return GantryPlan(arr, sig, rel)


def predict_conditioning(
    geom: GantryGeometry, poses: F64, spec: BoardSpec, lens: LensModel, noise_px: float = 0.1
) -> tuple[dict[str, float], float]:
    """Predicted 1-sigma of the physical quantities and the smallest relative singular
    value for a pose set, with the given geometry and corner noise."""
    fit_tt = float(np.ptp(poses[:, 4])) > 1e-9
    packer = _Packer(geom, fit_tt)
    P = spec.corner_points_mm().reshape(-1, 3)
    T = geom.T_cam_board(poses)
    p = np.einsum("nij,kj->nki", T[:, :3, :3], P) + T[:, None, :3, 3]
    q = lens.project(p)
    W, H = lens.imagersize
    mask = (
        (p[..., 2] > 0)
        & (q[..., 0] > 0)
        & (q[..., 0] < W - 1)
        & (q[..., 1] > 0)
        & (q[..., 1] < H - 1)
    ).astype(float)
    x0 = packer.x0()

    def fun(x: F64) -> F64:
        return _residuals(packer.unpack(x), poses, P, q, mask, lens)

    from scipy.optimize._numdiff import approx_derivative

    J = np.asarray(approx_derivative(fun, x0, method="2-point"), dtype=np.float64)
    col = np.linalg.norm(J, axis=0)
    col[col == 0] = 1e-300
    sv = np.linalg.svd(J / col, compute_uv=False)
    cov = np.linalg.pinv(J.T @ J) * noise_px**2
    return _sigmas(packer, x0, cov), float(sv[-1] / sv[0])
