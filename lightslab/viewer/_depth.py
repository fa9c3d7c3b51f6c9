"""Per-sample disparity of a light slab from its own samples.

Method: a plane sweep over disparity with photo-consistency costs, filtered cost volumes and
an occlusion-aware visibility term, for every uv sample of the slab:

1. **Matching cost** (Hosni, Rhemann, Bleyer, Rother & Gelautz, "Fast cost-volume filtering
   for visual correspondence and beyond", IEEE TPAMI 35(2), 2013): for a reference view
   ``(iv, iu)`` and candidate disparity ``d``, each neighbouring uv sample ``(iv + dv, iu +
   du)`` (``|du|, |dv| <= ring``) is read, bilinearly, at the st position the convention of
   :class:`~lightslab.lightfield.SlabDepth` predicts; the cost is the truncated colour
   difference blended with the truncated gradient difference,
   ``(1 - a) min(|dI|, tau_c) + a min(|dgrad|, tau_g)`` (intensities in 0..1).
2. **Visibility** (Kang, Szeliski & Chai, "Handling occlusions in dense multi-view stereo",
   CVPR 2001, temporal selection): of the neighbours' costs at a pixel, only the best half
   is averaged, so a point hidden from some neighbours is still matched by the others.
   Neighbours whose read falls outside the st image do not vote.
3. **Edge-aware aggregation** (Hosni et al. 2013): every disparity slice of the cost volume
   is smoothed by a guided filter (He, Sun & Tang, ECCV 2010) with the reference view as
   guide (``cv2.ximgproc.guidedFilter``).
4. **Winner-take-all with sub-step refinement**: the minimum over the sweep, refined by the
   parabola through it and its two neighbours.
5. **Confidence** in ``[0, 1]``: the product of the cost curve's peak ratio (``1 - c1 / c2``,
   ``c2`` the best cost at least two steps from the minimum; flat curves from low texture
   score low) and a cross-view consistency check (the neighbour views' own disparities at
   the reprojected position must agree: occlusion boundaries and mismatches score low),
   each mapped to full trust above a threshold (``peak_full``; agreement 0.9).

All disparities are in st pixels per uv column step with the convention of
:class:`~lightslab.lightfield.SlabDepth` (``slab.disparity_steps()``). Cost and refinement
loops run in numba, parallel over image rows; a rich progress bar counts uv samples.
"""

from __future__ import annotations

from typing import Any

import cv2
import numba as nb
import numpy as np
from numpy.typing import ArrayLike, NDArray
from tqdm import tqdm

from lightslab.lightfield import (
    F32,
    LightField,
    LightSlab,
    LightslabError,
    SampleSource,
    SlabDepth,
    as_source,
    fetch_tagged,
    tagged_src,
)


class DepthError(LightslabError, ValueError):
    """Bad depth-estimation arguments."""


# -- sample access ----------------------------------------------------------------------------
@nb.njit(parallel=True, cache=True)
def _decode_rgb(src: Any, k: int, nv: int, nu: int, nt: int, ns: int) -> Any:
    """Every sample of slab ``k`` as float32 RGB in 0..1, through the source's own fetch."""
    out = np.empty((nv, nu, nt, ns, 3), dtype=np.float32)
    for i in nb.prange(nv * nu):
        iv = i // nu
        iu = i % nu
        for r in range(nt):
            for c in range(ns):
                p = fetch_tagged(src, k, iv, iu, r, c)
                out[iv, iu, r, c, 0] = np.float32(p & np.uint64(0xFF)) / 255.0
                out[iv, iu, r, c, 1] = np.float32((p >> np.uint64(16)) & np.uint64(0xFF)) / 255.0
                out[iv, iu, r, c, 2] = np.float32((p >> np.uint64(32)) & np.uint64(0xFF)) / 255.0
    return out


def slab_images(lf: LightField | SampleSource, k: int) -> F32:
    """(NV, NU, NT, NS, 3) float32 RGB in 0..1 of slab ``k`` (raw or compressed source)."""
    source = as_source(lf)
    nv, nu, nt, ns = source.slabs[k].shape
    return _decode_rgb(tagged_src(source), k, nv, nu, nt, ns)


def _features(imgs: F32) -> F32:
    """(NV, NU, NT, NS, 5) float32: RGB and the central-difference gradients (d/dcol,
    d/drow) of the grey level (0 on the image border)."""
    grey = imgs.mean(axis=-1, dtype=np.float32)
    feat = np.zeros((*imgs.shape[:4], 5), np.float32)
    feat[..., :3] = imgs
    feat[..., 1:-1, 3] = 0.5 * (grey[..., 2:] - grey[..., :-2])
    feat[..., 1:-1, :, 4] = 0.5 * (grey[..., 2:, :] - grey[..., :-2, :])
    return feat


# -- cost volume ------------------------------------------------------------------------------
@nb.njit(parallel=True, cache=True)
def _cost_volume(
    feat: Any,
    iv: int,
    iu: int,
    nbrs: Any,
    shifts: Any,
    grad_weight: float,
    tau_c: float,
    tau_g: float,
    out: Any,
) -> None:
    """``out[r, c, i]``: best-half mean cost of reference view (iv, iu) at disparity step i.

    ``feat``: (NV, NU, NT, NS, 5) float32 (r, g, b, d/dx grey, d/dy grey); ``nbrs[n] = (dv,
    du)``; ``shifts[i, n] = (row shift, col shift)`` in st pixels. A shift is the same for
    every pixel, so each neighbour row is interpolated vertically once, then horizontally.
    """
    nv, nu, nt, ns = feat.shape[0], feat.shape[1], feat.shape[2], feat.shape[3]
    n_steps = shifts.shape[0]
    n_nb = nbrs.shape[0]
    w_c = (1.0 - grad_weight) / 3.0
    c_max = (1.0 - grad_weight) * tau_c + grad_weight * tau_g
    for r in nb.prange(nt):
        cost = np.empty((n_nb, ns), dtype=np.float32)
        valid = np.zeros((n_nb, ns), dtype=np.bool_)
        tmp = np.empty(n_nb, dtype=np.float32)
        row = np.empty((ns, 5), dtype=np.float32)
        ref = feat[iv, iu, r]
        for i in range(n_steps):
            for n in range(n_nb):
                valid[n, :] = False
                jv = iv + nbrs[n, 0]
                ju = iu + nbrs[n, 1]
                if jv < 0 or jv >= nv or ju < 0 or ju >= nu:
                    continue
                y = r + shifts[i, n, 0]
                if y < 0.0 or y > nt - 1:
                    continue
                y0 = int(np.floor(y))
                y1 = min(y0 + 1, nt - 1)
                wy = np.float32(y - y0)
                a = feat[jv, ju, y0]
                b = feat[jv, ju, y1]
                for c in range(ns):
                    for ch in range(5):
                        row[c, ch] = a[c, ch] + wy * (b[c, ch] - a[c, ch])
                dx = shifts[i, n, 1]
                xs = int(np.floor(dx))
                wx = np.float32(dx - xs)
                step = 1 if wx > 0 else 0
                c_lo = max(0, -xs)
                c_hi = min(ns, ns - xs - step)
                for c in range(c_lo, c_hi):
                    x0 = c + xs
                    x1 = x0 + step
                    dc = np.float32(0.0)
                    for ch in range(3):
                        v = row[x0, ch] + wx * (row[x1, ch] - row[x0, ch])
                        dc += abs(v - ref[c, ch])
                    vx = row[x0, 3] + wx * (row[x1, 3] - row[x0, 3])
                    vy = row[x0, 4] + wx * (row[x1, 4] - row[x0, 4])
                    dg = min(abs(vx - ref[c, 3]) + abs(vy - ref[c, 4]), tau_g)
                    cost[n, c] = w_c * min(dc, 3.0 * tau_c) + grad_weight * dg
                    valid[n, c] = True
            for c in range(ns):
                m = 0
                for n in range(n_nb):
                    if valid[n, c]:
                        # insertion into the sorted prefix tmp[:m]
                        v = cost[n, c]
                        j = m
                        while j > 0 and tmp[j - 1] > v:
                            tmp[j] = tmp[j - 1]
                            j -= 1
                        tmp[j] = v
                        m += 1
                if m == 0:
                    out[r, c, i] = c_max
                    continue
                h = (m + 1) // 2
                s = np.float32(0.0)
                for j in range(h):
                    s += tmp[j]
                out[r, c, i] = s / h


@nb.njit(parallel=True, cache=True)
def _winner(volume: Any, d0: float, step: float, refine: bool, disp: Any, peak: Any) -> None:
    """Minimum over the sweep (with a parabola refinement) and the peak ratio 1 - c1 / c2."""
    nt, ns, n = volume.shape
    for r in nb.prange(nt):
        for c in range(ns):
            best = 0
            c1 = volume[r, c, 0]
            for i in range(1, n):
                if volume[r, c, i] < c1:
                    c1 = volume[r, c, i]
                    best = i
            c2 = np.float32(np.inf)
            for i in range(n):
                if abs(i - best) > 1 and volume[r, c, i] < c2:
                    c2 = volume[r, c, i]
            off = 0.0
            if refine and 0 < best < n - 1:
                a = volume[r, c, best - 1]
                b = volume[r, c, best + 1]
                den = a - 2.0 * c1 + b
                if den > 1e-12:
                    off = 0.5 * (a - b) / den
                    off = min(0.5, max(-0.5, off))
            disp[r, c] = d0 + (best + off) * step
            if np.isfinite(c2) and c2 > 0.0:
                peak[r, c] = max(0.0, 1.0 - c1 / c2)
            else:
                peak[r, c] = 0.0


@nb.njit(parallel=True, cache=True)
def _consistency(disp: Any, nbrs: Any, sc: float, sr: float, sigma: float, out: Any) -> None:
    """``out[iv, iu, r, c]``: agreement in [0, 1] of the best-agreeing neighbour's disparity
    at the reprojected st position with the sample's own (Gaussian, width ``sigma``)."""
    nv, nu, nt, ns = disp.shape
    for i in nb.prange(nv * nu * nt):
        iv = i // (nu * nt)
        iu = (i // nt) % nu
        r = i % nt
        for c in range(ns):
            d = disp[iv, iu, r, c]
            best = 0.0
            for n in range(nbrs.shape[0]):
                jv = iv + nbrs[n, 0]
                ju = iu + nbrs[n, 1]
                if jv < 0 or jv >= nv or ju < 0 or ju >= nu:
                    continue
                y = int(np.floor(r + d * sr * nbrs[n, 0] + 0.5))
                x = int(np.floor(c + d * sc * nbrs[n, 1] + 0.5))
                if y < 0 or y >= nt or x < 0 or x >= ns:
                    continue
                e = (disp[jv, ju, y, x] - d) / sigma
                a = np.exp(-0.5 * e * e)
                if a > best:
                    best = a
            out[iv, iu, r, c] = best


# -- disparity range --------------------------------------------------------------------------
def _auto_range(feat: F32, sc: float, sr: float, tau: tuple[float, float]) -> tuple[float, float]:
    """Disparity range of a slab from a wide coarse sweep of its centre view: the 2nd to 98th
    percentile of confident winners, padded by 1 pixel (or 25 % of the span)."""
    nv, nu, nt, ns = feat.shape[:4]
    iv, iu = nv // 2, nu // 2
    nbrs = np.array([(dv, du) for dv in (-1, 0, 1) for du in (-1, 0, 1) if (dv, du) != (0, 0)], np.int64)
    half = max(2.0, 0.15 * max(nt, ns))
    ds = np.arange(-half, half + 1e-9, 0.5)
    vol = np.empty((nt, ns, ds.size), np.float32)
    shifts = _shifts(ds, nbrs, sc, sr)
    _cost_volume(feat, iv, iu, nbrs, shifts, 0.5, tau[0], tau[1], vol)
    vol = _box_slices(vol, 3)
    disp = np.empty((nt, ns), np.float32)
    peak = np.empty((nt, ns), np.float32)
    _winner(vol, float(ds[0]), 0.5, False, disp, peak)
    good = disp[peak > np.quantile(peak, 0.5)]
    lo, hi = np.quantile(good, [0.02, 0.98]) if good.size else (-1.0, 1.0)
    pad = max(1.0, 0.25 * (hi - lo))
    return float(lo - pad), float(hi + pad)


_CV_CHANNELS = 128  # OpenCV's Python binding wraps at most 128 channels an array


def _box_slices(vol: F32, radius: int) -> F32:
    k = 2 * radius + 1
    out = np.empty_like(vol)
    for i0 in range(0, vol.shape[2], _CV_CHANNELS):
        part = np.ascontiguousarray(vol[..., i0 : i0 + _CV_CHANNELS])
        out[..., i0 : i0 + _CV_CHANNELS] = cv2.blur(part, (k, k), borderType=cv2.BORDER_REFLECT).reshape(
            part.shape
        )
    return out


def _shifts(ds: NDArray[np.float64], nbrs: NDArray[np.int64], sc: float, sr: float) -> NDArray[np.float64]:
    """(steps, neighbours, 2) st shifts (row, col) of each neighbour at each disparity."""
    sh = np.empty((ds.size, nbrs.shape[0], 2))
    sh[:, :, 0] = ds[:, None] * sr * nbrs[None, :, 0]
    sh[:, :, 1] = ds[:, None] * sc * nbrs[None, :, 1]
    return sh


def _guided(guide: F32, vol: F32, radius: int, eps: float) -> F32:
    """Guided filter over every disparity slice."""
    out = np.empty_like(vol)
    gf = cv2.ximgproc.createGuidedFilter(guide, radius, eps)
    for i0 in range(0, vol.shape[2], _CV_CHANNELS):
        part = np.ascontiguousarray(vol[..., i0 : i0 + _CV_CHANNELS])
        out[..., i0 : i0 + _CV_CHANNELS] = gf.filter(part).reshape(part.shape)
    return out


# -- the estimator ----------------------------------------------------------------------------
def estimate_depth(
    lf_or_source: LightField | SampleSource,
    slab: int = 0,
    *,
    progress: bool = True,
    d_range: tuple[float, float] | None = None,
    n_steps: int = 33,
    radius: int = 2,
    eps: float = 1e-4,
    aggregation: str = "guided",
    refine: bool = True,
    ring: int = 1,
    grad_weight: float = 0.5,
    tau_color: float = 0.1,
    tau_grad: float = 0.04,
    consistency_sigma: float = 0.5,
    peak_full: float = 0.04,
) -> SlabDepth:
    """Disparity and confidence of every sample of slab ``slab`` (module docstring).

    Knobs: ``d_range`` the swept disparities (st pixels per uv step; default: found by a
    coarse sweep of the centre view), ``n_steps`` sweep steps, ``radius``/``eps`` the guided
    filter (``aggregation="box"`` for a box filter, ``"none"`` for per-pixel costs),
    ``refine`` the parabola sub-step refinement, ``ring`` the neighbourhood (uv steps),
    ``grad_weight``/``tau_color``/``tau_grad`` the cost, ``consistency_sigma`` the cross-view
    check's tolerance (st pixels), ``peak_full`` the peak ratio that earns full confidence.
    Returns float32 arrays of the slab's shape.
    """
    if not peak_full > 0:
        raise DepthError(f"peak_full must be > 0, got {peak_full}")
    disp, peak, agree = _estimate_parts(
        lf_or_source, slab, progress, d_range, n_steps, radius, eps, aggregation, refine, ring,
        grad_weight, tau_color, tau_grad, consistency_sigma,
    )  # fmt: skip
    # agreement above 0.9 (disparities within about sigma / 2) is full trust
    conf = np.clip(peak * (1.0 / peak_full), 0.0, 1.0) * np.clip(agree * (1.0 / 0.9), 0.0, 1.0)
    return SlabDepth(disp, conf.astype(np.float32))


def _estimate_parts(
    lf_or_source: LightField | SampleSource,
    slab: int,
    progress: bool,
    d_range: tuple[float, float] | None,
    n_steps: int,
    radius: int,
    eps: float,
    aggregation: str,
    refine: bool,
    ring: int,
    grad_weight: float,
    tau_color: float,
    tau_grad: float,
    consistency_sigma: float,
) -> tuple[F32, F32, F32]:
    """(disparity, peak ratio, cross-view agreement) of every sample (``estimate_depth``)."""
    source = as_source(lf_or_source)
    if not 0 <= slab < len(source.slabs):
        raise DepthError(f"slab {slab} out of range (light field has {len(source.slabs)})")
    if n_steps < 3 or n_steps > 4096:
        raise DepthError(f"n_steps must be in 3..4096, got {n_steps}")
    if radius < 0 or ring < 1:
        raise DepthError(f"radius must be >= 0 and ring >= 1, got radius {radius}, ring {ring}")
    if aggregation not in ("guided", "box", "none"):
        raise DepthError(f"aggregation must be guided, box or none, got {aggregation!r}")
    s: LightSlab = source.slabs[slab]
    nv, nu, nt, ns = s.shape
    if nv * nu < 2:
        raise DepthError(f"slab {slab} has a single uv sample: no parallax to estimate depth from")
    sc, sr = s.disparity_steps()  # a row step scales by the slab's sampling ratio
    imgs = slab_images(source, slab)
    feat = _features(imgs)
    tau = (tau_color, tau_grad)
    if d_range is None:
        d_range = _auto_range(feat, sc, sr, tau)
    lo, hi = float(d_range[0]), float(d_range[1])
    if not (np.isfinite(lo) and np.isfinite(hi) and hi > lo):
        raise DepthError(f"d_range must be two finite numbers lo < hi, got {d_range}")
    ds = np.linspace(lo, hi, n_steps)
    step = float(ds[1] - ds[0])
    nbrs = np.array(
        [(dv, du) for dv in range(-ring, ring + 1) for du in range(-ring, ring + 1) if (dv, du) != (0, 0)],
        np.int64,
    )
    shifts = _shifts(ds, nbrs, sc, sr)
    disp = np.empty((nv, nu, nt, ns), np.float32)
    peak = np.empty((nv, nu, nt, ns), np.float32)
    vol = np.empty((nt, ns, n_steps), np.float32)
    with tqdm(total=nv * nu, desc=f"depth of slab {slab}", unit="view", disable=not progress) as bar:
        for iv in range(nv):
            for iu in range(nu):
                _cost_volume(feat, iv, iu, nbrs, shifts, grad_weight, tau_color, tau_grad, vol)
                if aggregation == "guided" and radius > 0:
                    agg = _guided(imgs[iv, iu], vol, radius, eps)
                elif aggregation == "box" and radius > 0:
                    agg = _box_slices(vol, radius)
                else:
                    agg = vol
                _winner(agg, lo, step, refine, disp[iv, iu], peak[iv, iu])
                bar.update()
    agree = np.empty_like(disp)
    near = np.array([(dv, du) for dv, du in nbrs if max(abs(dv), abs(du)) == 1], np.int64)
    _consistency(disp, near, sc, sr, float(consistency_sigma), agree)
    return disp, peak, agree


# -- exact disparity of points ----------------------------------------------------------------
def disparity_of_points(slab: LightSlab, xyz_world: ArrayLike) -> NDArray[np.float64]:
    """(N, 3) world points -> (N,) disparity under the :class:`SlabDepth` convention.

    The disparity is the derivative of the st index at which a point is seen with respect to
    the uv index, divided by ``slab.disparity_steps()``, taken at the centre of the uv grid
    and averaged over the column and row directions (for parallel uv and st planes both are
    equal and constant over the grid: the value is exact). Points on the
    st plane get 0; points where the derivative is undefined (on the uv plane) get NaN.
    """
    X = np.asarray(xyz_world, dtype=np.float64)
    if X.ndim != 2 or X.shape[1] != 3:
        raise ValueError(f"disparity_of_points: xyz_world must be (N, 3), got {X.shape}")
    Xh = np.concatenate([X, np.ones((X.shape[0], 1))], axis=1)
    nv, nu = slab.shape[:2]
    cu, cv = 0.5 * (nu - 1), 0.5 * (nv - 1)
    sc, sr = slab.disparity_steps()
    plane = slab.st.plane

    def st_index(iu: float, iv: float) -> NDArray[np.float64]:
        P = slab.uv.tex_to_xyzw(slab.index_to_uv(np.array([iu, iv])))
        # the line through P and X meets the st plane at (pi . P) X - (pi . X) P
        Y = (P @ plane) * Xh - (Xh @ plane)[:, None] * P[None, :]
        th = slab.st.xyzw_to_tex_h(Y)
        with np.errstate(divide="ignore", invalid="ignore"):
            return slab.st_to_index(th[:, :2] / th[:, 2:3])

    h = 0.5
    d_col = (st_index(cu + h, cv)[:, 0] - st_index(cu - h, cv)[:, 0]) / (2 * h) / sc
    d_row = (st_index(cu, cv + h)[:, 1] - st_index(cu, cv - h)[:, 1]) / (2 * h) / sr
    if nu < 2:
        return d_row
    if nv < 2:
        return d_col
    return 0.5 * (d_col + d_row)
