"""Lens calibration with mrcal, staged as ``mrcal-calibrate-cameras`` does.

Stages: ``mrcal.seed_stereographic`` (focal seed from OpenCV's homography-based
``initCameraMatrix2D``), a geometry-only solve, a ``LENSMODEL_STEREOGRAPHIC`` core solve,
then the target model with its extra parameters seeded near zero (rational terms pushed
further down for ``OPENCV8``; for splined models the core stays fixed, as mrcal does), with
outlier rejection, regularisation and board-warp estimation.

Units: board geometry in mm (``object_spacing = square_mm``), so distances reported here
(the st-plane distance of the uncertainty) are in mm. Pixels: (0, 0) is the centre of the
top-left pixel.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import mrcal
import numpy as np

from lightslab.lightfield import F64, LightslabError

from ._board import BoardSpec
from ._detect import BoardDetection
from ._lens import LensModel

MODELS = {
    "opencv8": "LENSMODEL_OPENCV8",
    "splined": "LENSMODEL_SPLINED_STEREOGRAPHIC_order=3_Nx=16_Ny=12_fov_x_deg={fov}",
    "pinhole": "LENSMODEL_PINHOLE",
}

#: Below this largest board tilt (deg) the focal length is not determined.
MIN_TILT_DEG = 10.0

#: Fewest board observations for a calibration (mrcal needs several non-coplanar views).
MIN_OBSERVATIONS = 4


class CalibrationError(LightslabError, ValueError):
    """A calibration that cannot be done or trusted; the message says what to add."""


@dataclass
class IntrinsicsResult:
    """One camera's calibration and its quality figures (pixels unless stated)."""

    lens: LensModel
    model: Any  # mrcal.cameramodel, with optimization_inputs for uncertainty
    rms_px: float
    n_observations: int
    n_points: int
    n_outliers: int
    sources: list[str]
    per_image_rms_px: F64
    residuals_px: F64  # (Nobs, Ny, Nx, 2), outliers and missing corners are NaN
    observations: F64  # (Nobs, Ny, Nx, 3) after outlier rejection (weight < 0 = ignored)
    distance_mm: float
    grid_q: F64  # (gh, gw, 2) pixels where the uncertainty is evaluated
    uncertainty_px: F64  # (gh, gw) 1-sigma worst-direction projection stdev at distance_mm
    cross_validation_px: F64 | None = None  # (gh, gw) |diff| of odd vs even models
    solve_s: float = 0.0
    warnings: list[str] = field(default_factory=list)

    def summary(self) -> dict[str, Any]:
        fx, fy, cx, cy = (float(v) for v in self.lens.intrinsics[:4])
        out: dict[str, Any] = {
            "lensmodel": self.lens.lensmodel,
            "imagersize": list(self.lens.imagersize),
            "fx": fx,
            "fy": fy,
            "cx": cx,
            "cy": cy,
            "rms_px": self.rms_px,
            "observations": self.n_observations,
            "points": self.n_points,
            "outliers": self.n_outliers,
            "distance_mm": self.distance_mm,
            "uncertainty_px_median": float(np.median(self.uncertainty_px)),
            "uncertainty_px_max": float(np.max(self.uncertainty_px)),
            "uncertainty_px_centre": float(
                self.uncertainty_px[
                    self.uncertainty_px.shape[0] // 2, self.uncertainty_px.shape[1] // 2
                ]
            ),
            "solve_s": self.solve_s,
        }
        if self.cross_validation_px is not None:
            out["cross_validation_px_median"] = float(np.nanmedian(self.cross_validation_px))
            out["cross_validation_px_max"] = float(np.nanmax(self.cross_validation_px))
        return out

    def save(self, path: str | Path) -> Path:
        p = Path(path)
        p.parent.mkdir(parents=True, exist_ok=True)
        self.model.write(str(p))
        return p


def lensmodel_name(model: str, imagersize: tuple[int, int], fov_x_deg: float | None = None) -> str:
    """``opencv8`` / ``splined`` / ``pinhole`` or a full ``LENSMODEL_...`` name."""
    if model.startswith("LENSMODEL_"):
        return model
    if model not in MODELS:
        raise CalibrationError(
            f"unknown lens model {model!r}; one of {sorted(MODELS)} or LENSMODEL_..."
        )
    name = MODELS[model]
    if "{fov}" in name:
        fov = 100 if fov_x_deg is None else round(fov_x_deg)
        name = name.format(fov=int(fov))
    return name


def _focal_seed(obs: F64, spec: BoardSpec, imagersize: tuple[int, int]) -> float:
    """Focal length (px) from board homographies (Zhang's closed form via OpenCV)."""
    P = spec.corner_points_mm().reshape(-1, 3).astype(np.float32)
    objs, imgs = [], []
    for g in obs:
        m = g[..., 2].ravel() > 0
        if m.sum() >= 6:
            objs.append(P[m])
            imgs.append(g[..., :2].reshape(-1, 2)[m].astype(np.float32))
    try:
        K = cv2.initCameraMatrix2D(objs, imgs, imagersize)
        f = float(np.sqrt(K[0, 0] * K[1, 1]))
    except cv2.error:
        f = float("nan")
    if not np.isfinite(f) or f <= 0:
        f = 0.8 * imagersize[0]
    return f


def _solve(
    obs: F64,
    spec: BoardSpec,
    imagersize: tuple[int, int],
    lensmodel: str,
    rng: np.random.Generator,
    outlier_rejection: bool = True,
) -> tuple[dict[str, Any], dict[str, Any]]:
    """The staged solve; returns ``(optimization_inputs, stats)``. ``obs`` is modified
    (outliers get weight < 0), as mrcal does."""
    n = len(obs)
    indices_frame_camera = np.column_stack([np.arange(n), np.zeros(n)]).astype(np.int32)
    ifcc = np.column_stack([indices_frame_camera, indices_frame_camera[:, 1] - 1]).astype(np.int32)
    imagersizes = np.array([imagersize], dtype=np.int32)
    focal = _focal_seed(obs, spec, imagersize)
    intrinsics, rt_cam_ref, rt_ref_frame = mrcal.seed_stereographic(  # type: ignore[misc]
        imagersizes=imagersizes,
        focal_estimate=focal,
        indices_frame_camera=indices_frame_camera,
        observations=obs,
        object_spacing=spec.square_mm,
    )
    common = dict(
        observations_board=obs,
        indices_frame_camintrinsics_camextrinsics=ifcc,
        imagersizes=imagersizes,
        calibration_object_spacing=spec.square_mm,
        do_apply_regularization=False,
        do_apply_outlier_rejection=False,
        do_optimize_calobject_warp=False,
        verbose=False,
    )
    for core in (False, True):
        mrcal.optimize(
            intrinsics=intrinsics,
            rt_cam_ref=rt_cam_ref,
            rt_ref_frame=rt_ref_frame,
            lensmodel="LENSMODEL_STEREOGRAPHIC",
            do_optimize_intrinsics_core=core,
            do_optimize_intrinsics_distortions=False,
            **common,
        )
    n_new = mrcal.lensmodel_num_params(lensmodel) - intrinsics.shape[-1]
    new = (rng.random((1, n_new)) - 0.5) * 2e-6
    m = re.search("OPENCV([0-9]+)", lensmodel)
    if m and int(m.group(1)) >= 8:
        new[..., 5:8] *= 1e-3  # rational terms near 0: avoids scale ~ 0/0 (mrcal's note)
    if lensmodel == "LENSMODEL_PINHOLE":
        intr = intrinsics[:, :4].copy()
    else:
        intr = np.concatenate([intrinsics, new], axis=-1)
    splined = lensmodel.startswith("LENSMODEL_SPLINED_STEREOGRAPHIC_")
    inputs: dict[str, Any] = dict(
        intrinsics=intr,
        rt_cam_ref=rt_cam_ref,
        rt_ref_frame=rt_ref_frame,
        points=None,
        observations_board=obs,
        indices_frame_camintrinsics_camextrinsics=ifcc,
        observations_point=None,
        indices_point_camintrinsics_camextrinsics=None,
        lensmodel=lensmodel,
        imagersizes=imagersizes,
        calobject_warp=None,
        do_optimize_intrinsics_core=not splined,
        do_optimize_intrinsics_distortions=lensmodel != "LENSMODEL_PINHOLE",
        do_optimize_extrinsics=False,
        do_optimize_frames=True,
        do_optimize_calobject_warp=False,
        calibration_object_spacing=spec.square_mm,
        do_apply_outlier_rejection=outlier_rejection,
        do_apply_regularization=True,
        verbose=False,
    )
    mrcal.optimize(**inputs)
    inputs["calobject_warp"] = np.zeros(2)
    inputs["do_optimize_calobject_warp"] = True
    stats = mrcal.optimize(**inputs)
    return inputs, stats


def board_residuals(inputs: dict[str, Any]) -> F64:
    """(Nobs, Ny, Nx, 2) reprojection residuals (projected - observed, px) of a solved
    monocular problem, board warp included."""
    obj = mrcal.ref_calibration_object(optimization_inputs=inputs)  # (Ny, Nx, 3)
    rt = inputs["rt_ref_frame"]
    p_cam = mrcal.transform_point_rt(rt[:, None, None, :], obj[None, ...])
    q = mrcal.project(np.ascontiguousarray(p_cam), inputs["lensmodel"], inputs["intrinsics"][0])
    return q - inputs["observations_board"][..., :2]


def imager_grid(imagersize: tuple[int, int], gridn_width: int = 32) -> F64:
    """(gh, gw, 2) pixel grid over the whole imager, corners included."""
    w, h = imagersize
    gh = max(2, round(gridn_width * h / w))
    xs = np.linspace(0, w - 1, gridn_width)
    ys = np.linspace(0, h - 1, gh)
    return np.stack(np.meshgrid(xs, ys), axis=-1)


def projection_uncertainty_grid(model: Any, q: F64, distance_mm: float) -> F64:
    """1-sigma worst-direction projection uncertainty (px) of points at ``distance_mm``
    along the rays of pixels ``q`` (mrcal.projection_uncertainty, 'mean-pcam')."""
    lensmodel, intr = model.intrinsics()
    v = np.asarray(mrcal.unproject(np.ascontiguousarray(q), lensmodel, intr, normalize=True))
    return np.asarray(
        mrcal.projection_uncertainty(v * distance_mm, model=model, what="worstdirection-stdev")
    )


def projection_difference(lens_a: LensModel, lens_b: LensModel, distance_mm: float, q: F64) -> F64:
    """|project_b(unproject_a(q) at distance_mm) - q| (px), same camera frame (no implied
    transform); the direct comparison against a known true lens."""
    v = lens_a.unproject(q)
    v = v / np.linalg.norm(v, axis=-1, keepdims=True) * distance_mm
    return np.linalg.norm(lens_b.project(v) - q, axis=-1)


def calibrate_intrinsics(
    detections: Sequence[BoardDetection],
    spec: BoardSpec,
    model: str = "opencv8",
    *,
    distance_mm: float = 500.0,
    cross_validate: bool = True,
    outlier_rejection: bool = True,
    gridn_width: int = 32,
    seed: int = 0,
) -> IntrinsicsResult:
    """Calibrate one camera from board detections (all the same imager size).

    ``distance_mm`` is where the uncertainty is evaluated: the st plane's distance from the
    camera. Raises :class:`CalibrationError` with what to add when there are too few
    observations.
    """
    import time

    dets = list(detections)
    if len(dets) < MIN_OBSERVATIONS:
        raise CalibrationError(
            f"{len(dets)} usable board images; need at least {MIN_OBSERVATIONS} (better 15+, "
            "tilted 30-45 degrees and covering the corners of the imager)"
        )
    sizes = {d.imagersize for d in dets}
    if len(sizes) != 1:
        raise CalibrationError(
            f"images of several sizes {sorted(sizes)}; calibrate one camera at a time"
        )
    imagersize = next(iter(sizes))
    fov = 2 * np.degrees(
        np.arctan2(
            imagersize[0] / 2, _focal_seed(np.stack([d.grid for d in dets]), spec, imagersize)
        )
    )
    lensmodel = lensmodel_name(model, imagersize, fov_x_deg=min(170.0, fov * 1.3))
    rng = np.random.default_rng(seed)
    obs = np.stack([d.grid for d in dets]).astype(np.float64)
    t0 = time.perf_counter()
    inputs, stats = _solve(obs, spec, imagersize, lensmodel, rng, outlier_rejection)
    solve_s = time.perf_counter() - t0
    # Fronto-parallel boards only: focal length trades against board distance (all views
    # are nearly the same homography up to scale), so the fit is ill-conditioned.
    R = mrcal.R_from_r(inputs["rt_ref_frame"][:, :3])
    tilt_deg = np.degrees(np.arccos(np.clip(np.abs(R[:, 2, 2]), 0.0, 1.0)))
    if tilt_deg.max() < MIN_TILT_DEG:
        raise CalibrationError(
            f"ill-conditioned: every board is within {tilt_deg.max():.1f} degrees of "
            f"fronto-parallel, so focal length and board distance are confounded; add views "
            f"with the board tilted 30-45 degrees (at least {MIN_TILT_DEG:g}) in several directions"
        )
    cm = mrcal.cameramodel(optimization_inputs=inputs, icam_intrinsics=0)
    lens = LensModel.from_cameramodel(cm)
    resid = board_residuals(inputs)
    bad = obs[..., 2] <= 0
    resid = np.where(bad[..., None], np.nan, resid)
    with np.errstate(invalid="ignore"):
        per_image = np.sqrt(np.nanmean(np.sum(resid**2, axis=-1).reshape(len(obs), -1), axis=1))
    n_points = int((np.stack([d.grid for d in dets])[..., 2] > 0).sum())
    q = imager_grid(imagersize, gridn_width)
    unc = projection_uncertainty_grid(cm, q, distance_mm)
    res = IntrinsicsResult(
        lens=lens,
        model=cm,
        rms_px=float(stats["rms_reproj_error__pixels"]),
        n_observations=len(obs),
        n_points=n_points,
        n_outliers=int(stats.get("Noutliers_board", stats.get("Noutliers", 0))),
        sources=[d.source for d in dets],
        per_image_rms_px=per_image,
        residuals_px=resid,
        observations=obs,
        distance_mm=distance_mm,
        grid_q=q,
        uncertainty_px=unc,
        solve_s=solve_s,
    )
    if cross_validate:
        if len(dets) >= 2 * MIN_OBSERVATIONS:
            halves = []
            for part in (0, 1):
                o = np.stack([d.grid for d in dets[part::2]]).astype(np.float64)
                inp, _ = _solve(
                    o, spec, imagersize, lensmodel, np.random.default_rng(seed), outlier_rejection
                )
                halves.append(mrcal.cameramodel(optimization_inputs=inp, icam_intrinsics=0))
            difflen, *_ = mrcal.projection_diff(
                halves, distance=distance_mm, gridn_width=gridn_width, use_uncertainties=True
            )
            res.cross_validation_px = np.asarray(difflen)
        else:
            res.warnings.append(
                f"cross-validation skipped: {len(dets)} images, need {2 * MIN_OBSERVATIONS}"
            )
    worst = np.argsort(per_image)[::-1][:3]
    for i in worst:
        if per_image[i] > 3 * max(res.rms_px, 1e-3) and per_image[i] > 0.5:
            res.warnings.append(
                f"{res.sources[i]}: residual rms {per_image[i]:.2f} px, "
                f"{per_image[i] / res.rms_px:.1f}x "
                "the overall rms; check that image"
            )
    return res


def plot_intrinsics(result: IntrinsicsResult, path: str | Path) -> Path:
    """Residual vectors over the imager, residual histogram and the uncertainty map."""
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.figure import Figure

    p = Path(path)
    fig = Figure(figsize=(15, 4.5))
    axes = fig.subplots(1, 3)
    obs = result.observations
    m = np.isfinite(result.residuals_px).all(axis=-1)
    xy = obs[..., :2][m]
    r = result.residuals_px[m]
    w, h = result.lens.imagersize
    ax = axes[0]
    ax.quiver(xy[:, 0], xy[:, 1], r[:, 0], r[:, 1], np.hypot(r[:, 0], r[:, 1]), angles="xy")
    ax.set_xlim(-0.5, w - 0.5)
    ax.set_ylim(h - 0.5, -0.5)
    ax.set_aspect("equal")
    ax.set_title(f"residuals (rms {result.rms_px:.3f} px)")
    ax = axes[1]
    ax.hist(r.ravel(), bins=60)
    ax.set_title(f"residual histogram; {result.n_outliers} outliers")
    ax.set_xlabel("px")
    ax = axes[2]
    q = result.grid_q
    cs = ax.contourf(q[..., 0], q[..., 1], result.uncertainty_px, levels=12)
    fig.colorbar(cs, ax=ax, label="px (1 sigma)")
    ax.plot(xy[:, 0], xy[:, 1], ",", color="w", alpha=0.3)
    ax.set_xlim(-0.5, w - 0.5)
    ax.set_ylim(h - 0.5, -0.5)
    ax.set_aspect("equal")
    ax.set_title(f"projection uncertainty at {result.distance_mm:g} mm")
    fig.suptitle(f"{Path(result.lens.lensmodel).name}: {result.n_observations} images")
    fig.tight_layout()
    fig.savefig(p, dpi=80)
    return p
