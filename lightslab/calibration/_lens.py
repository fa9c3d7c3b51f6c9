"""Lens models: a thin, typed wrapper over mrcal's ``(lensmodel, intrinsics)`` pair.

Conventions (mrcal's and OpenCV's)
----------------------------------
* Camera frame: x right, y down, z forward; units of ``p_cam`` are arbitrary (mm here).
* Pixel ``(0, 0)`` is the *centre* of the top-left pixel; ``x`` runs along columns.
* ``LENSMODEL_OPENCV8`` intrinsics are ``fx fy cx cy k1 k2 p1 p2 k3 k4 k5 k6``, the same
  order as OpenCV's distortion vector, so ``cv2.projectPoints`` and ``mrcal.project``
  agree on it.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import mrcal
import numpy as np
from numpy.typing import ArrayLike, NDArray

from lightslab.lightfield import F64, LightslabError


class LensError(LightslabError, ValueError):
    """A lens description that cannot be used; the message names the file."""


@dataclass(frozen=True)
class LensModel:
    """An mrcal lens model plus its imager size ``(width, height)`` in pixels."""

    lensmodel: str
    intrinsics: F64
    imagersize: tuple[int, int]

    def __post_init__(self) -> None:
        intr = np.asarray(self.intrinsics, dtype=np.float64).ravel()
        try:
            n = mrcal.lensmodel_num_params(self.lensmodel)
        except Exception as exc:
            raise LensError(f"unknown mrcal lens model {self.lensmodel!r}") from exc
        if intr.size != n:
            raise LensError(f"{self.lensmodel} takes {n} intrinsics, got {intr.size}")
        if not np.isfinite(intr).all():
            raise LensError("intrinsics must be finite")
        object.__setattr__(self, "intrinsics", intr)
        object.__setattr__(self, "imagersize", (int(self.imagersize[0]), int(self.imagersize[1])))

    # -- constructors ---------------------------------------------------------------------
    @classmethod
    def pinhole(
        cls, fx: float, fy: float, cx: float, cy: float, width: int, height: int
    ) -> LensModel:
        return cls(
            "LENSMODEL_PINHOLE", np.array([fx, fy, cx, cy], dtype=np.float64), (width, height)
        )

    @classmethod
    def opencv8(cls, K: ArrayLike, dist: ArrayLike, width: int, height: int) -> LensModel:
        """From an OpenCV camera matrix and distortion vector (up to 8 terms)."""
        K_ = np.asarray(K, dtype=np.float64)
        d = np.zeros(8)
        dd = np.asarray(dist, dtype=np.float64).ravel()[:8]
        d[: dd.size] = dd
        intr = np.concatenate([[K_[0, 0], K_[1, 1], K_[0, 2], K_[1, 2]], d])
        return cls("LENSMODEL_OPENCV8", intr, (width, height))

    @classmethod
    def from_cameramodel(cls, model: Any) -> LensModel:
        """From an ``mrcal.cameramodel`` or a path to a ``.cameramodel`` file."""
        if isinstance(model, str | Path):
            p = Path(model)
            if not p.is_file():
                raise LensError(f"{p}: no such camera model file")
            try:
                model = mrcal.cameramodel(str(p))
            except Exception as exc:
                raise LensError(f"{p}: not a readable mrcal .cameramodel ({exc})") from exc
        lensmodel, intr = model.intrinsics()
        w, h = model.imagersize()
        return cls(str(lensmodel), np.asarray(intr, dtype=np.float64), (int(w), int(h)))

    def to_cameramodel(self) -> Any:
        return mrcal.cameramodel(
            intrinsics=(self.lensmodel, self.intrinsics),
            imagersize=np.array(self.imagersize, dtype=np.int32),
            rt_ref_cam=np.zeros(6),
        )

    # -- properties ------------------------------------------------------------------------
    @property
    def width(self) -> int:
        return self.imagersize[0]

    @property
    def height(self) -> int:
        return self.imagersize[1]

    @property
    def fxy(self) -> F64:
        return self.intrinsics[:2].copy()

    @property
    def cxy(self) -> F64:
        return self.intrinsics[2:4].copy()

    @property
    def is_pinhole(self) -> bool:
        return self.lensmodel == "LENSMODEL_PINHOLE"

    @property
    def K(self) -> F64:
        fx, fy, cx, cy = self.intrinsics[:4]
        return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])

    # -- projection ------------------------------------------------------------------------
    def project(self, p_cam: ArrayLike) -> F64:
        """(..., 3) camera-frame points -> (..., 2) pixels. Points behind the camera are
        not masked here; callers check ``z > 0`` (see :func:`project_masked`)."""
        p = np.ascontiguousarray(p_cam, dtype=np.float64)
        if self.is_pinhole:
            fx, fy, cx, cy = self.intrinsics
            with np.errstate(divide="ignore", invalid="ignore"):
                return np.stack(
                    [fx * p[..., 0] / p[..., 2] + cx, fy * p[..., 1] / p[..., 2] + cy], axis=-1
                )
        return np.asarray(mrcal.project(p, self.lensmodel, self.intrinsics), dtype=np.float64)

    def unproject(self, q: ArrayLike) -> F64:
        """(..., 2) pixels -> (..., 3) ray directions in the camera frame (not unit)."""
        qq = np.ascontiguousarray(q, dtype=np.float64)
        if self.is_pinhole:
            fx, fy, cx, cy = self.intrinsics
            return np.stack(
                [(qq[..., 0] - cx) / fx, (qq[..., 1] - cy) / fy, np.ones(qq.shape[:-1])], axis=-1
            )
        return np.asarray(mrcal.unproject(qq, self.lensmodel, self.intrinsics), dtype=np.float64)

    def unproject_dense(self, q: F64, step_px: float = 8.0) -> F64:
        """Fast :meth:`unproject` of many pixels: exact unprojection on a grid every
        ``step_px`` pixels, then bicubic interpolation of the normalised ray ``(x/z, y/z)``.

        Lens maps are smooth, so the interpolation error is ~1e-5 px (tested); mrcal's
        iterative unprojection costs ~2 us per point, this ~50 ns.
        """
        from scipy.interpolate import RectBivariateSpline

        if self.is_pinhole:
            return self.unproject(q)
        w, h = self.imagersize
        gx = np.arange(-2 * step_px, w + 2 * step_px, step_px)
        gy = np.arange(-2 * step_px, h + 2 * step_px, step_px)
        grid = np.stack(np.meshgrid(gx, gy), axis=-1)
        v = self.unproject(grid)
        nx = v[..., 0] / v[..., 2]
        ny = v[..., 1] / v[..., 2]
        sx = RectBivariateSpline(gy, gx, nx, kx=3, ky=3)
        sy = RectBivariateSpline(gy, gx, ny, kx=3, ky=3)
        qy = q[..., 1].ravel()
        qx = q[..., 0].ravel()
        out = np.stack([sx.ev(qy, qx), sy.ev(qy, qx), np.ones(qx.size)], axis=-1)
        return out.reshape(*q.shape[:-1], 3)


def project_masked(
    lens: LensModel, p_cam: F64, min_z: float = 1e-9
) -> tuple[F64, NDArray[np.bool_]]:
    """:meth:`LensModel.project` plus a mask of points in front of the camera (``z > 0``)
    and inside the imager (pixel centres from -0.5 to size - 0.5)."""
    q = lens.project(p_cam)
    w, h = lens.imagersize
    front = p_cam[..., 2] > min_z * np.linalg.norm(p_cam, axis=-1)
    with np.errstate(invalid="ignore"):
        inside = (
            front
            & np.isfinite(q).all(axis=-1)
            & (q[..., 0] >= -0.5)
            & (q[..., 0] <= w - 0.5)
            & (q[..., 1] >= -0.5)
            & (q[..., 1] <= h - 0.5)
        )
    return q, inside
