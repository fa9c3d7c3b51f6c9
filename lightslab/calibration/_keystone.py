"""Keystone reprojection (paper section 3.2): resample one capture onto the slab's st grid.

The map runs *from* the st sample grid *to* camera pixels (inverse mapping, so every st
sample gets exactly one value):

``(col, row) -> (s, t)`` by the slab's sample-centre convention (``slab.index_to_st``),
``(s, t) -> X`` homogeneous world point (``slab.st.tex_to_xyzw``, canonical ``w >= 0``),
``X -> p_cam = [R | t]_cam_world X`` (a ray vector; ``z > 0`` is in front of the camera),
``p_cam -> pixel`` by the lens (pinhole analytically, others with ``mrcal.project``).

The first three steps are one 3x3 matrix ``G`` (st index -> camera ray). It is computed in
float64 from the exact products, then Hartley-conditioned: index coordinates are centred
and scaled (``T_idx``) and ``G`` is divided by its norm, so the evaluation never divides
by ``H33`` and keeps full precision when ``H33 -> 0`` (the st grid's origin on the camera's
horizon) or the st plane is nearly edge-on. The sign of ``w`` (``p_cam.z``) is checked per
sample: samples behind the camera or outside the imager are invalid.

Conventions
-----------
* Pixels: ``(0, 0)`` is the centre of the top-left pixel; the imager spans
  ``[-0.5, W - 0.5] x [-0.5, H - 0.5]``. st samples: row ``r``, column ``c`` as in
  :class:`lightslab.lightfield.LightSlab` (rows top-first, t up).
* ``T_world_cam`` maps camera to world coordinates (OpenCV camera frame, mm).

Filters and precision
---------------------
``cv2.remap`` quantises sample positions to 1/32 px (``INTER_BITS = 5``) and has no area
filter. The exact float64 paths here (numba) avoid that; ``benchmarks/calibration.py``
measures both (PSNR of each against a float64 reference and ms/image).
:data:`DEFAULT_EXACT` records the per-filter choice made from that measurement.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Literal

import cv2
import numba
import numpy as np
from numpy.typing import NDArray

from lightslab.lightfield import F64, LightSlab, LightslabError

from ._lens import LensModel

Filter = Literal["nearest", "bilinear", "bicubic", "lanczos4", "area"]
FILTERS: tuple[Filter, ...] = ("nearest", "bilinear", "bicubic", "lanczos4", "area")

_CV_INTERP = {
    "nearest": cv2.INTER_NEAREST,
    "bilinear": cv2.INTER_LINEAR,
    "bicubic": cv2.INTER_CUBIC,
    "lanczos4": cv2.INTER_LANCZOS4,
}

#: Per filter: use the exact float64 path (True) or cv2.remap on precomputed fixed-point
#: maps (False). Measured (benchmarks/calibration.py, 640x480 -> 256x256): cv2's 1/32 px
#: positions differ from the exact path by 52-57 dB PSNR, changing the reprojection's own
#: PSNR (24-44 dB against the true st image) by <= 0.06 dB, while the numba float64 path
#: is 7-20x slower (bilinear 16-25 ms vs ~1 ms); nearest uses rounded integer maps and is
#: identical. So cv2 everywhere; ``exact=True`` remains for reference measurements.
DEFAULT_EXACT: dict[str, bool] = {
    "nearest": False,
    "bilinear": False,
    "bicubic": False,
    "lanczos4": False,
    "area": False,
}

#: Largest supersampling factor per axis of the area filter (memory: NS*NT*k^2 samples).
AREA_MAX_FACTOR = 8


class KeystoneError(LightslabError, ValueError):
    """The capture cannot be reprojected (camera sees none of the st plane, bad shapes)."""


def st_index_to_ray_matrix(slab: LightSlab, T_world_cam: F64) -> tuple[F64, F64]:
    """``(G_n, T_idx)``: camera ray ``p_cam ~ G_n @ T_idx @ (col, row, 1)``, conditioned.

    ``G_n`` has unit Frobenius norm and is signed so that ``p_cam.z > 0`` means the st
    point is in front of the camera (canonical ``w >= 0`` of :class:`Quad`).
    """
    T = np.asarray(T_world_cam, dtype=np.float64)
    if T.shape != (4, 4) or not np.isfinite(T).all():
        raise KeystoneError("T_world_cam must be a finite 4x4 matrix")
    T_cam_world = np.linalg.inv(T)
    P = T_cam_world[:3, :]  # 3x4 [R | t]
    (ss, os_), (st_, ot) = slab.st_index_affine()
    if ss == 0 or st_ == 0:
        raise KeystoneError(f"{slab.name}: st grid needs at least 2 samples per axis")
    A_idx = np.array([[1.0 / ss, 0.0, -os_ / ss], [0.0, 1.0 / st_, -ot / st_], [0.0, 0.0, 1.0]])
    G = P @ slab.st.M @ A_idx  # (col,row,1) -> p_cam, exact float64 product
    ns, nt = slab.st_samples
    # Hartley conditioning: index range [-0.5, n - 0.5] -> [-1, 1] on each axis.
    T_idx = np.array(
        [[2.0 / ns, 0.0, -(ns - 1) / ns], [0.0, 2.0 / nt, -(nt - 1) / nt], [0.0, 0.0, 1.0]]
    )
    G_n = G @ np.linalg.inv(T_idx)
    G_n /= np.linalg.norm(G_n)
    return G_n, T_idx


def st_to_pixel_homography(slab: LightSlab, T_world_cam: F64, K: F64) -> F64:
    """3x3 ``H`` with ``pixel ~ H @ (col, row, 1)`` for a pinhole camera ``K`` (float64,
    unit norm, sign such that ``w > 0`` in front of the camera). For reporting and
    cv2.warpPerspective; the maps below evaluate the conditioned factors instead."""
    G_n, T_idx = st_index_to_ray_matrix(slab, T_world_cam)
    H = np.asarray(K, dtype=np.float64) @ G_n @ T_idx
    return H / np.linalg.norm(H)


def _grid_rays(slab: LightSlab, T_world_cam: F64, k_col: int = 1, k_row: int = 1) -> F64:
    """(NT*k_row, NS*k_col, 3) camera rays of st sub-samples (cell-centred sub-grid)."""
    G_n, T_idx = st_index_to_ray_matrix(slab, T_world_cam)
    ns, nt = slab.st_samples
    cols = (np.arange(ns * k_col) + 0.5) / k_col - 0.5
    rows = (np.arange(nt * k_row) + 0.5) / k_row - 0.5
    # idx_n = T_idx @ (c, r, 1): separable affine, then one 3x3 product.
    cn = T_idx[0, 0] * cols + T_idx[0, 2]
    rn = T_idx[1, 1] * rows + T_idx[1, 2]
    M = G_n
    p = (
        M[None, None, :, 0] * cn[None, :, None]
        + M[None, None, :, 1] * rn[:, None, None]
        + M[None, None, :, 2]
    )
    return p


def _rays_to_pixels(lens: LensModel, p: F64) -> tuple[F64, NDArray[np.bool_]]:
    norm = np.sqrt(np.einsum("...i,...i->...", p, p))
    front = p[..., 2] > 1e-12 * norm
    pp = np.where(front[..., None], p, np.array([0.0, 0.0, 1.0]))
    if lens.is_pinhole:
        fx, fy, cx, cy = lens.intrinsics
        q = np.stack([fx * pp[..., 0] / pp[..., 2] + cx, fy * pp[..., 1] / pp[..., 2] + cy], -1)
    else:
        q = lens.project(pp)
    w, h = lens.imagersize
    with np.errstate(invalid="ignore"):
        inside = (
            front
            & np.isfinite(q).all(axis=-1)
            & (q[..., 0] >= -0.5)
            & (q[..., 0] <= w - 0.5)
            & (q[..., 1] >= -0.5)
            & (q[..., 1] <= h - 0.5)
        )
    q = np.where(inside[..., None], q, -1e4)
    return q, inside


@dataclass
class KeystoneMap:
    """Precomputed st-grid -> camera-pixel maps for one capture pose (build once per pose,
    apply per image). ``map_xy`` is (NT, NS, 2) float64 pixel positions; ``valid`` marks st
    samples whose ray hits the imager in front of the camera."""

    slab: LightSlab
    lens: LensModel
    T_world_cam: F64
    map_xy: F64
    valid: NDArray[np.bool_]
    footprint_px: tuple[float, float]
    _fixed: tuple[NDArray[np.int16], NDArray[np.uint16]] = field(repr=False)
    _nearest: NDArray[np.int16] = field(repr=False)
    _area: tuple[NDArray[np.int16], NDArray[np.uint16], NDArray[np.bool_], int, int] | None = field(
        default=None, repr=False
    )

    @property
    def coverage(self) -> float:
        """Fraction of st samples seen by the capture."""
        return float(self.valid.mean())

    def area_maps(
        self,
    ) -> tuple[NDArray[np.int16], NDArray[np.uint16], NDArray[np.bool_], int, int]:
        """Supersampled maps of the area filter: ``k`` sub-samples per st cell per axis,
        ``k = ceil(footprint)`` along each axis (anisotropic, so an edge-on plane is
        filtered along its compressed axis only), capped at :data:`AREA_MAX_FACTOR`."""
        if self._area is None:
            fc, fr = self.footprint_px
            kc = int(min(AREA_MAX_FACTOR, max(1, math.ceil(fc - 1e-6))))
            kr = int(min(AREA_MAX_FACTOR, max(1, math.ceil(fr - 1e-6))))
            p = _grid_rays(self.slab, self.T_world_cam, kc, kr)
            q, inside = _rays_to_pixels(self.lens, p)
            m1, m2 = cv2.convertMaps(
                q[..., 0].astype(np.float32), q[..., 1].astype(np.float32), cv2.CV_16SC2
            )
            self._area = (np.asarray(m1, np.int16), np.asarray(m2, np.uint16), inside, kc, kr)
        return self._area  # type: ignore[return-value]

    def apply(
        self,
        image: NDArray[np.generic],
        filter: Filter | str = "bilinear",
        *,
        exact: bool | None = None,
        fill: float = 0.0,
    ) -> NDArray[np.generic]:
        """Resample ``image`` (H, W) or (H, W, C) onto the st grid: (NT, NS[, C]), same
        dtype. Invalid samples get ``fill``. ``exact`` picks the float64 path (default per
        :data:`DEFAULT_EXACT`)."""
        img: NDArray[Any] = np.asarray(image)
        w, h = self.lens.imagersize
        if img.shape[:2] != (h, w):
            raise KeystoneError(
                f"image is {img.shape[1]}x{img.shape[0]} but the lens model is {w}x{h}"
            )
        if filter not in FILTERS:
            raise KeystoneError(f"unknown filter {filter!r}; one of {FILTERS}")
        use_exact = DEFAULT_EXACT[filter] if exact is None else exact
        if filter == "area":
            m1, m2, inside, _, _ = self.area_maps()
            if use_exact:
                big = exact_remap(img, _area_xy(self), "bilinear")
            else:
                big = cv2.remap(img, m1, m2, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
            # Box-average the k x k sub-samples of each cell: INTER_AREA with an integer
            # factor is an exact box filter; coverage-weight so partial cells stay unbiased.
            ns, nt = self.slab.st_samples
            wgt = inside.astype(np.float32)
            bigf = big.astype(np.float32) * (wgt[..., None] if big.ndim == 3 else wgt)
            num = cv2.resize(bigf, (ns, nt), interpolation=cv2.INTER_AREA)
            den = cv2.resize(wgt, (ns, nt), interpolation=cv2.INTER_AREA)
            with np.errstate(invalid="ignore", divide="ignore"):
                out = num / (den[..., None] if num.ndim == 3 else den)
            out = _to_dtype(out, img.dtype)
        elif use_exact:
            out = exact_remap(img, self.map_xy, filter)
        elif filter == "nearest":
            # Rounded integer maps: fixed-point maps would truncate the 1/32 fraction.
            out = cv2.remap(
                img, self._nearest, None, cv2.INTER_NEAREST, borderMode=cv2.BORDER_REPLICATE
            )
        else:
            m1, m2 = self._fixed
            out = cv2.remap(img, m1, m2, _CV_INTERP[filter], borderMode=cv2.BORDER_REPLICATE)
        mask = self.valid if out.ndim == 2 else self.valid[..., None]
        return np.where(mask, out, np.asarray(fill, dtype=out.dtype))


def _area_xy(km: KeystoneMap) -> F64:
    _, _, _, kc, kr = km.area_maps()
    q, _ = _rays_to_pixels(km.lens, _grid_rays(km.slab, km.T_world_cam, kc, kr))
    return q


def _to_dtype(a: NDArray[Any], dtype: np.dtype[Any]) -> NDArray[Any]:
    if np.issubdtype(dtype, np.integer):
        info = np.iinfo(dtype)
        return np.clip(np.rint(np.nan_to_num(a)), info.min, info.max).astype(dtype)
    return np.nan_to_num(a).astype(dtype)


def build_keystone_map(slab: LightSlab, T_world_cam: F64, lens: LensModel) -> KeystoneMap:
    """Maps for one capture: st sample grid -> pixels of a camera at ``T_world_cam``.

    Raises :class:`KeystoneError` when the camera sees none of the st plane, or sees it
    exactly edge-on (centre of projection in the plane)."""
    T = np.asarray(T_world_cam, dtype=np.float64)
    if T.shape == (4, 4) and np.isfinite(T).all() and not slab.st.at_infinity:
        # In the plane, every st sample projects onto one image line (the homography has
        # rank 2): the "valid" samples would all read the horizon row.
        plane = slab.st.plane
        C = np.append(T[:3, 3], 1.0)
        dist = abs(float(plane @ C)) / float(np.linalg.norm(plane[:3]))
        centre = slab.st.centroid_xyzw()
        reach = float(np.linalg.norm(centre[:3] / centre[3] - T[:3, 3]))
        if dist <= 1e-12 * reach:
            raise KeystoneError(
                f"{slab.name}: the camera's centre of projection lies in the st plane, which "
                "it sees exactly edge-on (every st sample on one image line); move it off"
            )
    p = _grid_rays(slab, T_world_cam)
    q, inside = _rays_to_pixels(lens, p)
    if not inside.any():
        raise KeystoneError(
            f"{slab.name}: the camera sees none of the st plane from this pose (all st "
            "samples are behind the camera or outside the imager)"
        )
    # Footprint of one st cell in camera pixels along col and row (max over valid cells):
    # sets the area filter's supersampling.
    dc = np.diff(q, axis=1)
    dr = np.diff(q, axis=0)
    dq_c = np.hypot(dc[..., 0], dc[..., 1])
    dq_r = np.hypot(dr[..., 0], dr[..., 1])
    ok_c = inside[:, 1:] & inside[:, :-1]
    ok_r = inside[1:, :] & inside[:-1, :]
    fc = float(dq_c[ok_c].max()) if ok_c.any() else 1.0
    fr = float(dq_r[ok_r].max()) if ok_r.any() else 1.0
    m1, m2 = cv2.convertMaps(
        q[..., 0].astype(np.float32), q[..., 1].astype(np.float32), cv2.CV_16SC2
    )
    return KeystoneMap(
        slab=slab,
        lens=lens,
        T_world_cam=np.asarray(T_world_cam, dtype=np.float64),
        map_xy=q,
        valid=inside,
        footprint_px=(fc, fr),
        _fixed=(np.asarray(m1, np.int16), np.asarray(m2, np.uint16)),
        _nearest=np.floor(q + 0.5).astype(np.int16),
    )


def reproject_to_st(
    image: NDArray[np.generic],
    slab: LightSlab,
    T_world_cam: F64,
    lens: LensModel,
    filter: Filter | str = "bilinear",
    *,
    exact: bool | None = None,
) -> tuple[NDArray[np.generic], NDArray[np.bool_]]:
    """One-shot :func:`build_keystone_map` + :meth:`KeystoneMap.apply`:
    ``(st_image (NT, NS[, C]), valid (NT, NS))``."""
    km = build_keystone_map(slab, T_world_cam, lens)
    return km.apply(image, filter, exact=exact), km.valid


# -- exact float64 resampling (numba) ---------------------------------------------------------


@numba.njit(cache=True, fastmath=False)
def _cubic_w(t: float, a: float) -> tuple[float, float, float, float]:
    # Keys cubic with OpenCV's a = -0.75, taps at -1, 0, 1, 2.
    x0 = 1.0 + t
    x1 = t
    x2 = 1.0 - t
    w0 = ((a * x0 - 5 * a) * x0 + 8 * a) * x0 - 4 * a
    w1 = ((a + 2) * x1 - (a + 3)) * x1 * x1 + 1
    w2 = ((a + 2) * x2 - (a + 3)) * x2 * x2 + 1
    return w0, w1, w2, 1.0 - w0 - w1 - w2


@numba.njit(cache=True)
def _lanczos_w(t: float, out: np.ndarray) -> None:
    # OpenCV's Lanczos4: 8 taps at -3..4, normalised to sum 1.
    s = 0.0
    for i in range(8):
        x = t - (i - 3)
        if abs(x) < 1e-12:
            v = 1.0
        else:
            px = np.pi * x
            v = 4.0 * np.sin(px) * np.sin(px / 4.0) / (px * px)
        out[i] = v
        s += v
    for i in range(8):
        out[i] /= s


@numba.njit(cache=True, parallel=False)
def _remap_exact(img: np.ndarray, mx: np.ndarray, my: np.ndarray, kind: int) -> np.ndarray:
    H, W, C = img.shape
    NT, NS = mx.shape
    out = np.zeros((NT, NS, C), np.float64)
    wl_x = np.empty(8)
    wl_y = np.empty(8)
    for r in range(NT):
        for c in range(NS):
            x = mx[r, c]
            y = my[r, c]
            if kind == 0:  # nearest
                xi = min(max(int(np.floor(x + 0.5)), 0), W - 1)
                yi = min(max(int(np.floor(y + 0.5)), 0), H - 1)
                for ch in range(C):
                    out[r, c, ch] = img[yi, xi, ch]
                continue
            x0 = int(np.floor(x))
            y0 = int(np.floor(y))
            fx = x - x0
            fy = y - y0
            if kind == 1:
                ntap, base = 2, 0
                wx = (1.0 - fx, fx, 0.0, 0.0)
                wy = (1.0 - fy, fy, 0.0, 0.0)
            elif kind == 2:
                ntap, base = 4, -1
                wx = _cubic_w(fx, -0.75)
                wy = _cubic_w(fy, -0.75)
            else:
                ntap, base = 8, -3
                _lanczos_w(fx, wl_x)
                _lanczos_w(fy, wl_y)
                wx = (0.0, 0.0, 0.0, 0.0)
                wy = (0.0, 0.0, 0.0, 0.0)
            for ch in range(C):
                acc = 0.0
                for j in range(ntap):
                    yy = min(max(y0 + base + j, 0), H - 1)
                    wyj = wl_y[j] if kind == 3 else wy[j]
                    row = 0.0
                    for i in range(ntap):
                        xx = min(max(x0 + base + i, 0), W - 1)
                        wxi = wl_x[i] if kind == 3 else wx[i]
                        row += wxi * img[yy, xx, ch]
                    acc += wyj * row
                out[r, c, ch] = acc
    return out


_KIND = {"nearest": 0, "bilinear": 1, "bicubic": 2, "lanczos4": 3}


def exact_remap(image: NDArray[np.generic], map_xy: F64, filter: str) -> NDArray[np.generic]:
    """Resample ``image`` at float64 positions ``map_xy`` (..., 2) with no position
    quantisation (replicated borders, OpenCV's kernels). Returns ``image``'s dtype."""
    img = np.asarray(image)
    squeeze = img.ndim == 2
    img3 = (img[..., None] if squeeze else img).astype(np.float64)
    out = _remap_exact(
        np.ascontiguousarray(img3),
        np.ascontiguousarray(map_xy[..., 0]),
        np.ascontiguousarray(map_xy[..., 1]),
        _KIND[filter],
    )
    res = _to_dtype(out, img.dtype)
    return res[..., 0] if squeeze else res
