"""Gantry joint positions for a *lens* (intrinsics) calibration set.

:func:`plan_gantry_poses` needs a fitted lens and aims at the board centre; a lens set
needs the opposite: the board seen in every part of the imager (corners included, where
distortion is largest), at several tilts and distances, before any lens is known. With a
nominal pinhole guess (e.g. the rig file's camera) and the nominal gantry geometry, each
pose puts the board centre on a chosen pixel by solving pan/tilt, with the carriage
spread over its travel and the turntable tilting the board about its vertical axis.

Conventions: poses are ``(x_mm, y_mm, pan_rad, tilt_rad, turntable_rad)`` (commanded
joint values, :data:`POSE_COLUMNS`); pixels are mrcal's (``(0, 0)`` is the centre of the
top-left pixel); the board faces the home camera at the turntable axis, its centre on the
axis, as :func:`plan_gantry_poses` places it.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from scipy.optimize import least_squares

from lightslab.lightfield import F64

from ._board import BoardSpec
from ._gantry import GantryCalibrationError, GantryNominal, nominal_with_board
from ._lens import LensModel


def plan_lens_poses(
    spec: BoardSpec,
    lens_guess: LensModel,
    *,
    x_travel_mm: tuple[float, float] = (-400.0, 400.0),
    y_travel_mm: tuple[float, float] = (-200.0, 200.0),
    turntable_deg: Sequence[float] = (-35.0, -20.0, 0.0, 20.0, 35.0),
    n_poses: int = 30,
    nominal: GantryNominal | None = None,
    min_visible: float = 0.6,
    max_obliquity_deg: float = 55.0,
    pan_range_rad: tuple[float, float] = (-1.3, 1.3),
    tilt_range_rad: tuple[float, float] = (-1.0, 1.0),
    seed: int = 0,
) -> F64:
    """``(n_poses, 5)`` joint positions whose views put the board centre on a jittered
    grid of imager positions (its corners included), with at least ``min_visible`` of the
    board's corners in view of ``lens_guess`` and the board within ``max_obliquity_deg`` of
    facing the camera (markers stay decodable)."""
    nominal = nominal or GantryNominal()
    geom = nominal_with_board(spec, nominal)
    rng = np.random.default_rng(seed)
    W, H = lens_guess.imagersize
    P = spec.corner_points_mm().reshape(-1, 3)
    centre_b = np.array([spec.size_mm[0] / 2, spec.size_mm[1] / 2, 0.0, 1.0])
    g = max(2, int(np.ceil(np.sqrt(n_poses))))
    # pixel targets from edge to edge: the corners of the imager are where a lens model
    # is least constrained
    grid = [(i / (g - 1), j / (g - 1)) for j in range(g) for i in range(g)]
    rng.shuffle(grid)
    gx = np.linspace(*x_travel_mm, 3)
    gy = np.linspace(*y_travel_mm, 3)
    cos_max = np.cos(np.deg2rad(max_obliquity_deg))
    poses: list[F64] = []
    for k in range(n_poses):
        for attempt in range(40):
            fx, fy = grid[(k + attempt) % len(grid)]
            shrink = 0.8 - 0.4 * min(attempt, 20) / 20  # pull targets inwards on retries
            tx = (0.5 + (fx - 0.5) * shrink) * (W - 1) + rng.uniform(-0.03, 0.03) * W
            ty = (0.5 + (fy - 0.5) * shrink) * (H - 1) + rng.uniform(-0.03, 0.03) * H
            x = float(gx[(k + attempt) % 3] + rng.uniform(-0.1, 0.1) * np.ptp(x_travel_mm))
            y = float(gy[(k // 3 + attempt) % 3] + rng.uniform(-0.1, 0.1) * np.ptp(y_travel_mm))
            x = float(np.clip(x, *x_travel_mm))
            y = float(np.clip(y, *y_travel_mm))
            tt = np.deg2rad(turntable_deg[(k + attempt) % len(turntable_deg)])

            def resid(a: F64, x: float = x, y: float = y, tt: float = tt,
                      tx: float = tx, ty: float = ty) -> F64:
                T = geom.T_cam_board(np.array([[x, y, a[0], a[1], tt]]))[0]
                c = T @ centre_b
                if c[2] <= 1e-6:
                    return np.array([1e4, 1e4])
                return lens_guess.project(c[:3]) - np.array([tx, ty])

            a0 = np.zeros(2)
            sol = least_squares(resid, a0, bounds=([pan_range_rad[0], tilt_range_rad[0]],
                                                   [pan_range_rad[1], tilt_range_rad[1]]))
            if np.abs(sol.fun).max() > 2.0:
                continue
            pose = np.array([x, y, sol.x[0], sol.x[1], tt])
            T = geom.T_cam_board(pose[None])[0]
            p = P @ T[:3, :3].T + T[:3, 3]
            q = lens_guess.project(p)
            vis = (p[:, 2] > 0) & (q[:, 0] > 3) & (q[:, 0] < W - 4) & (q[:, 1] > 3) \
                & (q[:, 1] < H - 4)
            c = (T @ centre_b)[:3]
            cos_view = abs(T[:3, 2] @ c) / np.linalg.norm(c)
            if vis.mean() >= min_visible and cos_view >= cos_max:
                poses.append(pose)
                break
    if len(poses) < n_poses:
        raise GantryCalibrationError(
            f"could only place {len(poses)} of {n_poses} lens-calibration poses with the board "
            "in view; lower min_visible, use a smaller board, or widen the travel")
    return np.stack(poses)
