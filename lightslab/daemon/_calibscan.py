"""Calibration scans: a recipe of ``kind: calibration`` runs a lens set, fits the lens,
then a gantry set (planned with the fitted lens unless given), and fits the gantry, with
the same daemon, journal and resume as a light field scan.

Output directory (the recipe's ``output``)::

    raw/                         captures (PNG) + JSON sidecars, as in a scan store
    lens-observations.yaml       ``captures:`` of {image, x_mm, y_mm, pan_deg, tilt_deg,
    gantry-observations.yaml       turntable_deg} at the joints *read back* (what
                                   ``lightslab calibrate gantry`` reads)
    lens.cameramodel             mrcal's fit of the lens set
    gantry.yaml                  ``lightslab calibrate gantry``'s fit of the gantry set
    calibration.json             the fits' figures

Phases are the steps' ``k`` (0: lens, 1: gantry); ``iu`` numbers the poses of a phase.
Units: poses ``x_mm, y_mm, pan_rad, tilt_rad, turntable_rad`` as
:data:`lightslab.calibration.POSE_COLUMNS`, which are the drivers' joint units too.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from lightslab.calibration import (
    BoardSpec,
    DetectionError,
    GantryGeometry,
    GantryNominal,
    GantryObservation,
    LensModel,
    calibrate_intrinsics,
    detect_corners,
    load_board,
    load_pose_file,
    plan_gantry_poses,
    plan_lens_poses,
    read_image,
    solve_gantry,
)
from lightslab.lightfield import F64

from ._models import RecipeError
from ._plan import Step

PHASES = ("lens", "gantry")


def steps_from_poses(phase: int, poses: F64, first_index: int) -> list[Step]:
    """Steps of one phase from ``(N, 5)`` calibration poses (mm, rad)."""
    return [Step(first_index + i, phase, 0, i, float(p[4]), float(p[0]),
                 float(p[1]), float(p[2]), float(p[3])) for i, p in enumerate(poses)]


def read_pose_file(path: str | Path) -> F64:
    """Poses ``(N, 5)`` (mm, rad) from a ``calibrate plan`` file (``captures:`` in mm and
    degrees); problems name ``file:line:column``."""
    p = Path(path)
    if not p.is_file():
        raise RecipeError(f"{p}: no such pose file")
    return load_pose_file(p, error=RecipeError).poses()


def nominal_for(standoff_mm: float) -> GantryNominal:
    return GantryNominal(turntable_point_mm=(0.0, 0.0, float(standoff_mm)))


def lens_poses(spec_cfg: Any, board: BoardSpec, guess: LensModel, standoff_mm: float) -> F64:
    if spec_cfg.lens_poses is not None:
        return read_pose_file(spec_cfg.lens_poses)
    return plan_lens_poses(board, guess, x_travel_mm=spec_cfg.x_travel_mm,
                           y_travel_mm=spec_cfg.y_travel_mm, n_poses=spec_cfg.n_lens_poses,
                           nominal=nominal_for(standoff_mm), seed=spec_cfg.seed)


def gantry_poses(spec_cfg: Any, board: BoardSpec, lens: LensModel, standoff_mm: float) -> F64:
    if spec_cfg.gantry_poses is not None:
        return read_pose_file(spec_cfg.gantry_poses)
    return plan_gantry_poses(board, lens, x_travel_mm=spec_cfg.x_travel_mm,
                             y_travel_mm=spec_cfg.y_travel_mm, n_poses=spec_cfg.n_gantry_poses,
                             nominal=nominal_for(standoff_mm), seed=spec_cfg.seed).poses


def _sidecars(raw_dir: Path, phase: int) -> list[dict[str, Any]]:
    out = []
    for p in sorted(raw_dir.glob(f"k{phase}_*.json")):
        d = json.loads(p.read_text())
        if (raw_dir / d["image"]).is_file():
            out.append(d)
    return out


def write_observations(out_dir: Path, phase: int) -> Path:
    """The observation file of one phase, from its committed captures (joints read back)."""
    caps = []
    for d in _sidecars(out_dir / "raw", phase):
        j = d["joints_read_back"]
        caps.append({"image": f"raw/{d['image']}", "x_mm": j["x"], "y_mm": j["y"],
                     "pan_deg": math.degrees(j["pan"]), "tilt_deg": math.degrees(j["tilt"]),
                     "turntable_deg": math.degrees(j["turntable"])})
    path = out_dir / f"{PHASES[phase]}-observations.yaml"
    path.write_text(yaml.safe_dump({"kind": PHASES[phase], "units": "mm, degrees (joints read "
                                    "back after settling)", "captures": caps}, sort_keys=False))
    return path


def _detections(out_dir: Path, phase: int, board: BoardSpec) -> tuple[list[Any], list[F64], int]:
    dets, poses, skipped = [], [], 0
    for d in _sidecars(out_dir / "raw", phase):
        try:
            det = detect_corners(read_image(str(out_dir / "raw" / d["image"])), board,
                                 source=d["image"])
        except DetectionError:
            skipped += 1
            continue
        j = d["joints_read_back"]
        dets.append(det)
        poses.append(np.array([j["x"], j["y"], j["pan"], j["tilt"], j["turntable"]]))
    return dets, poses, skipped


#: Most of a set must show the board: a fit from the few captures that do is biased
#: towards the imager centre (lens) or towards a few poses (gantry).
MAX_SKIPPED = 0.25


def _enough(what: str, n_ok: int, skipped: int) -> None:
    n = n_ok + skipped
    if n == 0 or skipped > MAX_SKIPPED * n:
        raise RecipeError(
            f"only {n_ok} of {n} {what} captures show the board well enough to detect it; "
            "use a larger board (`lightslab board --square-mm`), a finer camera, or poses "
            "nearer the board, then run the calibration again")


def fit_lens(out_dir: Path, board: BoardSpec, model: str,
             distance_mm: float) -> tuple[LensModel, dict[str, Any]]:
    dets, _, skipped = _detections(out_dir, 0, board)
    _enough("lens", len(dets), skipped)
    res = calibrate_intrinsics(dets, board, model, distance_mm=distance_mm, cross_validate=False)
    res.save(out_dir / "lens.cameramodel")
    s = {k: v for k, v in res.summary().items() if isinstance(v, int | float | str)}
    s.update(images=len(dets), skipped=skipped)
    return res.lens, s


def fit_gantry(out_dir: Path, board: BoardSpec,
               lens: LensModel) -> tuple[GantryGeometry, dict[str, Any]]:
    dets, poses, skipped = _detections(out_dir, 1, board)
    _enough("gantry", len(dets), skipped)
    obs = [GantryObservation(p, d.grid, d.source) for p, d in zip(poses, dets, strict=True)]
    geom = solve_gantry(obs, board, lens)
    geom.save(out_dir / "gantry.yaml")
    rep = {k: float(v) for k, v in geom.report().items()}
    rep.update(images=len(dets), skipped=skipped)
    return geom, rep


def board_for(path: str) -> BoardSpec:
    try:
        return load_board(path)
    except ValueError as exc:
        raise RecipeError(str(exc)) from exc


def write_summary(out_dir: Path, parts: dict[str, Any]) -> None:
    (out_dir / "calibration.json").write_text(json.dumps(parts, indent=1, default=float))


def phase_steps(steps: Sequence[tuple[Step, bool]], phase: int) -> list[tuple[Step, bool]]:
    return [(s, c) for s, c in steps if s.k == phase]
