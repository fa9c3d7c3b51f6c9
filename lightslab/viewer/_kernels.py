"""Compiled resampling kernels (paper section 5, step 2), parallel over image rows.

Every kernel reads samples through ``fetch_tagged(src, k, iv, iu, row, col) -> uint64`` (see
``lightslab.lightfield.sources``), so raw and vector-quantised slabs share one code path,
specialised and inlined per source kind by numba.

Interpolation, in continuous sample indices (``fu, fv`` on the uv grid, ``fc, fr`` the st
column and row; integers are sample centres):

* mode 0, ``nearest``: the nearest uv sample and the nearest st sample;
* mode 1, ``uv``: bilinear over the 2 x 2 nearest uv samples, nearest in st;
* mode 2, ``uvst``: quadrilinear over 2 x 2 uv x 2 x 2 st samples;
* mode 3, ``depth``: the 2 x 2 uv samples, each read st-bilinearly where it sees the ray's
  scene point (per-sample disparity), weighted by visibility, faded to uvst where the depth
  is not trusted (``_depth_sample``).

Indices are clamped to the grid, so a ray at the very edge of a quadrilateral reads the
edge samples. ``disparity`` ``D`` moves the focal plane: the st position read from uv
sample ``(iu, iv)`` is shifted by ``D * (col_step * (iu - fu), row_step * (iv - fv))``
st pixels, ``(col_step, row_step) = LightSlab.disparity_steps()`` (the signs, with the row
scaled by the slab's sampling ratio, so that one ``D`` is one focal depth on both axes).
``aperture`` ``N > 1`` averages ``N x N`` lookups at uv offsets one grid step apart (the
synthetic aperture of section 3.2); offsets that leave the grid are dropped.
"""

from __future__ import annotations

import math
from typing import Any

import numba as nb
import numpy as np

from lightslab.lightfield import fetch_tagged

# Layout of the per-slab parameter rows (float64), filled by ``_params.slab_params``.
P_AUV, P_AST, P_G, P_AST_SIGN, P_CULLED = 0, 9, 18, 21, 22
P_UVAFF, P_STAFF, P_EUV, P_EST, P_SIGMA, P_N = 23, 27, 31, 43, 55, 57
P_WIDTH = 64

EDGE_EPS = 1e-9


@nb.njit(inline="always", cache=True)
def _clampi(i: int, n: int) -> int:
    if i < 0:
        return 0
    if i >= n:
        return n - 1
    return i


@nb.njit(cache=True)
def _acc(p: np.uint64, w: float, acc: np.ndarray) -> None:
    acc[0] += w * np.float32(p & np.uint64(0xFF))
    acc[1] += w * np.float32((p >> np.uint64(16)) & np.uint64(0xFF))
    acc[2] += w * np.float32((p >> np.uint64(32)) & np.uint64(0xFF))


@nb.njit(cache=True)
def _interp(
    src: Any,
    k: int,
    fu: float,
    fv: float,
    fc: float,
    fr: float,
    nu: int,
    nv: int,
    ns: int,
    nt: int,
    mode: int,
    dc: float,
    dr: float,
    weight: float,
    acc: np.ndarray,
) -> None:
    """Add ``weight`` times the interpolated sample at (fu, fv, fc, fr) into ``acc``."""
    if mode == 0:
        iu = _clampi(math.floor(fu + 0.5), nu)
        iv = _clampi(math.floor(fv + 0.5), nv)
        c = _clampi(math.floor(fc + dc * (iu - fu) + 0.5), ns)
        r = _clampi(math.floor(fr + dr * (iv - fv) + 0.5), nt)
        _acc(fetch_tagged(src, k, iv, iu, r, c), weight, acc)
        return
    u0 = math.floor(fu)
    v0 = math.floor(fv)
    wu = fu - u0
    wv = fv - v0
    for jv in range(2):
        iv_raw = int(v0) + jv
        iv = _clampi(iv_raw, nv)
        wy = wv if jv == 1 else 1.0 - wv
        for ju in range(2):
            iu_raw = int(u0) + ju
            iu = _clampi(iu_raw, nu)
            wx = wu if ju == 1 else 1.0 - wu
            w_uv = weight * wx * wy
            if w_uv == 0.0:
                continue
            sc = fc + dc * (iu_raw - fu)
            sr = fr + dr * (iv_raw - fv)
            if mode == 1:
                c = _clampi(math.floor(sc + 0.5), ns)
                r = _clampi(math.floor(sr + 0.5), nt)
                _acc(fetch_tagged(src, k, iv, iu, r, c), w_uv, acc)
            else:
                c0f = math.floor(sc)
                r0f = math.floor(sr)
                ws = sc - c0f
                wt = sr - r0f
                c0 = _clampi(int(c0f), ns)
                c1 = _clampi(int(c0f) + 1, ns)
                r0 = _clampi(int(r0f), nt)
                r1 = _clampi(int(r0f) + 1, nt)
                _acc(fetch_tagged(src, k, iv, iu, r0, c0), w_uv * (1.0 - ws) * (1.0 - wt), acc)
                _acc(fetch_tagged(src, k, iv, iu, r0, c1), w_uv * ws * (1.0 - wt), acc)
                _acc(fetch_tagged(src, k, iv, iu, r1, c0), w_uv * (1.0 - ws) * wt, acc)
                _acc(fetch_tagged(src, k, iv, iu, r1, c1), w_uv * ws * wt, acc)


@nb.njit(cache=True)
def _sample(
    src: Any,
    P: np.ndarray,
    k: int,
    fu: float,
    fv: float,
    fc: float,
    fr: float,
    mode: int,
    disparity: float,
    aperture: int,
    acc: np.ndarray,
) -> None:
    nu = int(P[k, P_N])
    nv = int(P[k, P_N + 1])
    ns = int(P[k, P_N + 2])
    nt = int(P[k, P_N + 3])
    dc = disparity * P[k, P_SIGMA]
    dr = disparity * P[k, P_SIGMA + 1]
    acc[0] = 0.0
    acc[1] = 0.0
    acc[2] = 0.0
    if aperture <= 1:
        _interp(src, k, fu, fv, fc, fr, nu, nv, ns, nt, mode, dc, dr, 1.0, acc)
        return
    half = 0.5 * (aperture - 1)
    count = 0
    for a in range(aperture):
        ov = a - half
        gv = fv + ov
        if gv < -0.5 or gv > nv - 0.5:
            continue
        for b in range(aperture):
            ou = b - half
            gu = fu + ou
            if gu < -0.5 or gu > nu - 0.5:
                continue
            count += 1
    if count == 0:
        _interp(src, k, fu, fv, fc, fr, nu, nv, ns, nt, mode, dc, dr, 1.0, acc)
        return
    w = 1.0 / count
    for a in range(aperture):
        ov = a - half
        gv = fv + ov
        if gv < -0.5 or gv > nv - 0.5:
            continue
        for b in range(aperture):
            ou = b - half
            gu = fu + ou
            if gu < -0.5 or gu > nu - 0.5:
                continue
            # Looking up from a uv offset keeps the focal plane: shift st the same way.
            _interp(
                src,
                k,
                gu,
                gv,
                fc + dc * ou,
                fr + dr * ov,
                nu,
                nv,
                ns,
                nt,
                mode,
                dc,
                dr,
                w,
                acc,
            )


_LANES = np.uint64(0x000000FF00FF00FF)
_HALF = np.uint64(0x0000008000800080)
_U8 = np.uint64(8)
_U16 = np.uint64(16)
_U32 = np.uint64(32)
_FF = np.uint64(0xFF)


@nb.njit(inline="always", cache=True)
def _blend4(
    p0: np.uint64,
    p1: np.uint64,
    p2: np.uint64,
    p3: np.uint64,
    w0: np.uint64,
    w1: np.uint64,
    w2: np.uint64,
    w3: np.uint64,
) -> np.uint64:
    """Weighted sum of four samples in 16-bit lanes (``r | g << 16 | b << 32``) with 8-bit
    weights summing to 256: one multiply per sample covers all three channels (255 * 256 <
    2**16, so lanes never carry), then round to nearest."""
    return ((p0 * w0 + p1 * w1 + p2 * w2 + p3 * w3 + _HALF) >> _U8) & _LANES


@nb.njit(inline="always", cache=True)
def _bilinear_weights(fa: float, fb: float) -> tuple[np.uint64, np.uint64, np.uint64, np.uint64]:
    """Bilinear weights for fractional offsets (fa, fb) in [0, 1), quantised to 1/256 and
    summing to exactly 256: (w00, w10, w01, w11) with the first index along a."""
    wa = np.uint64(int(fa * 256.0 + 0.5))
    wb = np.uint64(int(fb * 256.0 + 0.5))
    w11 = (wa * wb + np.uint64(128)) >> _U8
    return np.uint64(256) - wa - wb + w11, wa - w11, wb - w11, w11


@nb.njit(inline="always", cache=True)
def _st_bilinear(
    src: Any,
    k: int,
    iv: int,
    iu: int,
    r0: int,
    r1: int,
    c0: int,
    c1: int,
    w00: np.uint64,
    w10: np.uint64,
    w01: np.uint64,
    w11: np.uint64,
) -> np.uint64:
    """Bilinear st lookup in one uv sample's image."""
    return _blend4(
        fetch_tagged(src, k, iv, iu, r0, c0), fetch_tagged(src, k, iv, iu, r0, c1),
        fetch_tagged(src, k, iv, iu, r1, c0), fetch_tagged(src, k, iv, iu, r1, c1),
        w00, w10, w01, w11,
    )  # fmt: skip


@nb.njit(inline="always", cache=True)
def _uvst_fast(
    src: Any,
    k: int,
    fu: float,
    fv: float,
    fc: float,
    fr: float,
    nu: int,
    nv: int,
    ns: int,
    nt: int,
) -> np.uint64:
    """Quadrilinear lookup with the focal plane on st and a pinhole aperture: the st
    footprint and weights are shared by the four uv samples. Integer (SWAR) blending with
    8-bit weights: at most one level of rounding error per stage."""
    u0f = math.floor(fu)
    v0f = math.floor(fv)
    c0f = math.floor(fc)
    r0f = math.floor(fr)
    iu0 = _clampi(int(u0f), nu)
    iu1 = _clampi(int(u0f) + 1, nu)
    iv0 = _clampi(int(v0f), nv)
    iv1 = _clampi(int(v0f) + 1, nv)
    c0 = _clampi(int(c0f), ns)
    c1 = _clampi(int(c0f) + 1, ns)
    r0 = _clampi(int(r0f), nt)
    r1 = _clampi(int(r0f) + 1, nt)
    s00, s10, s01, s11 = _bilinear_weights(fc - c0f, fr - r0f)
    q00 = _st_bilinear(src, k, iv0, iu0, r0, r1, c0, c1, s00, s10, s01, s11)
    q10 = _st_bilinear(src, k, iv0, iu1, r0, r1, c0, c1, s00, s10, s01, s11)
    q01 = _st_bilinear(src, k, iv1, iu0, r0, r1, c0, c1, s00, s10, s01, s11)
    q11 = _st_bilinear(src, k, iv1, iu1, r0, r1, c0, c1, s00, s10, s01, s11)
    u00, u10, u01, u11 = _bilinear_weights(fu - u0f, fv - v0f)
    return _blend4(q00, q10, q01, q11, u00, u10, u01, u11)


@nb.njit(inline="always", cache=True)
def _uv_fast(
    src: Any,
    k: int,
    fu: float,
    fv: float,
    fc: float,
    fr: float,
    nu: int,
    nv: int,
    ns: int,
    nt: int,
) -> np.uint64:
    """Bilinear in uv, nearest in st (pinhole aperture, focal plane on st)."""
    u0f = math.floor(fu)
    v0f = math.floor(fv)
    iu0 = _clampi(int(u0f), nu)
    iu1 = _clampi(int(u0f) + 1, nu)
    iv0 = _clampi(int(v0f), nv)
    iv1 = _clampi(int(v0f) + 1, nv)
    c = _clampi(math.floor(fc + 0.5), ns)
    r = _clampi(math.floor(fr + 0.5), nt)
    u00, u10, u01, u11 = _bilinear_weights(fu - u0f, fv - v0f)
    return _blend4(
        fetch_tagged(src, k, iv0, iu0, r, c),
        fetch_tagged(src, k, iv0, iu1, r, c),
        fetch_tagged(src, k, iv1, iu0, r, c),
        fetch_tagged(src, k, iv1, iu1, r, c),
        u00,
        u10,
        u01,
        u11,
    )


@nb.njit(inline="always", cache=True)
def _nearest_fast(
    src: Any,
    k: int,
    fu: float,
    fv: float,
    fc: float,
    fr: float,
    nu: int,
    nv: int,
    ns: int,
    nt: int,
) -> np.uint64:
    return fetch_tagged(
        src,
        k,
        _clampi(math.floor(fv + 0.5), nv),
        _clampi(math.floor(fu + 0.5), nu),
        _clampi(math.floor(fr + 0.5), nt),
        _clampi(math.floor(fc + 0.5), ns),
    )


# -- mode 3, depth: neighbouring uv samples reprojected through per-sample disparity -----
# ``dbuf`` is float32 (N, 2) of (disparity, confidence) per sample, slab ``k``'s block at
# ``dmeta[k, 0]``, sample (iv, iu, row, col) at ``((iv * NU + iu) * NT + row) * NS + col``;
# ``dmeta[k, 1]`` is 1 where slab k has depth. ``missing[k]`` is set when a pixel needed
# the depth of a slab without it (the caller raises).
DEPTH_FIXED_POINT_ITERS = 1
DEPTH_VIS_SIGMA = 0.5  # disparity disagreement (st pixels per uv step) that halves a weight


@nb.njit(inline="always", cache=True)
def _didx(off: int, nu: int, nt: int, ns: int, iv: int, iu: int, x: float, y: float) -> int:
    """Flat index of the depth sample nearest st position (x = col, y = row), clamped."""
    c = _clampi(math.floor(x + 0.5), ns)
    r = _clampi(math.floor(y + 0.5), nt)
    return off + ((iv * nu + iu) * nt + r) * ns + c


@nb.njit(inline="always", cache=True)
def _on_image(x: float, y: float, ns: int, nt: int) -> bool:
    return -0.5 <= x <= ns - 0.5 and -0.5 <= y <= nt - 0.5


@nb.njit(cache=True)
def _depth_sample(
    src: Any,
    P: np.ndarray,
    dbuf: np.ndarray,
    dmeta: np.ndarray,
    missing: np.ndarray,
    k: int,
    fu: float,
    fv: float,
    fc: float,
    fr: float,
    disparity: float,
    acc: np.ndarray,
) -> None:
    """Depth-corrected colour of ray (fu, fv, fc, fr) into ``acc``.

    Each of the four neighbouring uv samples proposes the disparity ``D_j`` of the scene
    point it sees on the ray: a fixed-point iteration on its own disparity map at the st
    position where it would see the ray's point at ``D_j``. The ray's disparity ``D`` is the
    front-most (smallest) proposal that converged (an occluding surface hides what lies
    behind it). Each neighbour is then read (st-bilinear) where it
    sees the point at ``D``, with its uv-bilinear weight times a visibility weight
    ``1 / (1 + (e / sigma)^2)``, ``e`` the difference between its own disparity there and
    ``D`` (an occluded neighbour sees another depth). The result is faded to uvst (focal
    plane ``disparity``) by ``1 - confidence``. A neighbour whose read falls off its st
    image holds no data for the ray and neither proposes nor contributes.
    """
    nu = int(P[k, P_N])
    nv = int(P[k, P_N + 1])
    ns = int(P[k, P_N + 2])
    nt = int(P[k, P_N + 3])
    sc = P[k, P_SIGMA]
    sr = P[k, P_SIGMA + 1]
    acc[0] = 0.0
    acc[1] = 0.0
    acc[2] = 0.0
    if dmeta[k, 1] == 0:
        missing[k] = 1
        _interp(src, k, fu, fv, fc, fr, nu, nv, ns, nt, 2, disparity * sc, disparity * sr, 1.0, acc)
        return
    off = dmeta[k, 0]
    u0 = math.floor(fu)
    v0 = math.floor(fv)
    wu = fu - u0
    wv = fv - v0
    D = np.inf
    conf = 0.0
    D_any = 0.0
    conf_any = -1.0
    for jv in range(2):
        iv = _clampi(int(v0) + jv, nv)
        wy = wv if jv == 1 else 1.0 - wv
        for ju in range(2):
            iu = _clampi(int(u0) + ju, nu)
            if (wu if ju == 1 else 1.0 - wu) * wy == 0.0:
                continue
            ou = sc * (iu - fu)
            ov = sr * (iv - fv)
            Dj = dbuf[_didx(off, nu, nt, ns, iv, iu, fc, fr), 0]
            for _ in range(DEPTH_FIXED_POINT_ITERS):
                Dj = dbuf[_didx(off, nu, nt, ns, iv, iu, fc + Dj * ou, fr + Dj * ov), 0]
            x = fc + Dj * ou
            y = fr + Dj * ov
            if not _on_image(x, y, ns, nt):
                continue
            i = _didx(off, nu, nt, ns, iv, iu, x, y)
            cj = dbuf[i, 1]
            if cj > conf_any:
                D_any = Dj
                conf_any = cj
            if abs(dbuf[i, 0] - Dj) <= DEPTH_VIS_SIGMA and cj >= 0.25 and Dj < D:
                D = Dj
                conf = cj
    if not np.isfinite(D):
        # no neighbour settled on a trusted depth: its best guess, at its own confidence
        D = D_any
        conf = max(conf_any, 0.0)
    w_sum = 0.0
    c0a = 0.0
    c1a = 0.0
    c2a = 0.0
    for jv in range(2):
        iv = _clampi(int(v0) + jv, nv)
        wy = wv if jv == 1 else 1.0 - wv
        for ju in range(2):
            iu = _clampi(int(u0) + ju, nu)
            w = (wu if ju == 1 else 1.0 - wu) * wy
            if w == 0.0:
                continue
            x = fc + D * sc * (iu - fu)
            y = fr + D * sr * (iv - fv)
            if not _on_image(x, y, ns, nt):
                continue  # the neighbour did not record that point
            e = (dbuf[_didx(off, nu, nt, ns, iv, iu, x, y), 0] - D) * (1.0 / DEPTH_VIS_SIGMA)
            w = w / (1.0 + e * e)
            xf = math.floor(x)
            yf = math.floor(y)
            s00, s10, s01, s11 = _bilinear_weights(x - xf, y - yf)
            q = _st_bilinear(
                src, k, iv, iu, _clampi(int(yf), nt), _clampi(int(yf) + 1, nt),
                _clampi(int(xf), ns), _clampi(int(xf) + 1, ns), s00, s10, s01, s11,
            )  # fmt: skip
            c0a += w * np.float32(q & _FF)
            c1a += w * np.float32((q >> _U16) & _FF)
            c2a += w * np.float32((q >> _U32) & _FF)
            w_sum += w
    if w_sum <= 1e-6:
        conf = 0.0
    else:
        inv = conf / w_sum
        acc[0] = c0a * inv
        acc[1] = c1a * inv
        acc[2] = c2a * inv
    if conf < 0.998:
        if disparity == 0.0:
            p = _uvst_fast(src, k, fu, fv, fc, fr, nu, nv, ns, nt)
            rest = 1.0 - conf
            acc[0] += rest * np.float32(p & _FF)
            acc[1] += rest * np.float32((p >> _U16) & _FF)
            acc[2] += rest * np.float32((p >> _U32) & _FF)
        else:
            dc = disparity * sc
            dr = disparity * sr
            _interp(src, k, fu, fv, fc, fr, nu, nv, ns, nt, 2, dc, dr, 1.0 - conf, acc)


@nb.njit(inline="always", cache=True)
def _store_packed(out: np.ndarray, y: int, x: int, p: np.uint64) -> None:
    out[y, x, 0] = np.uint8(p & _FF)
    out[y, x, 1] = np.uint8((p >> _U16) & _FF)
    out[y, x, 2] = np.uint8((p >> _U32) & _FF)


@nb.njit(inline="always", cache=True)
def _store(out: np.ndarray, y: int, x: int, acc: np.ndarray) -> None:
    for c in range(3):
        val = acc[c] + 0.5
        if val < 0.0:
            val = 0.0
        elif val > 255.0:
            val = 255.0
        out[y, x, c] = np.uint8(val)


@nb.njit(inline="always", cache=True)
def _lin(P: np.ndarray, k: int, base: int, y: float) -> tuple[float, float]:
    """(slope, value at x = 0) along row ``y`` of the linear form ``P[k, base:base+3] . p``."""
    return P[k, base], P[k, base + 1] * y + P[k, base + 2]


@nb.njit(inline="always", cache=True)
def _clip(lo: float, hi: float, a: float, b: float) -> tuple[float, float]:
    """Intersect [lo, hi] with {x : a x + b >= 0}."""
    if a > 0.0:
        x0 = -b / a
        if x0 > lo:
            lo = x0
    elif a < 0.0:
        x1 = -b / a
        if x1 < hi:
            hi = x1
    elif b < 0.0:
        return 1.0, 0.0
    return lo, hi


@nb.njit(inline="always", cache=True)
def _row_interval(P: np.ndarray, k: int, y: float, sig_u: float, W: int) -> tuple[int, int]:
    """Pixel columns [x0, x1] of row ``y`` where slab ``k`` is valid with sign(h_uv[2]) =
    ``sig_u``. Every validity condition is linear in x along a row once the signs of
    h_uv[2] and h_st[2] are fixed, so the valid set is one interval."""
    sig_s = -P[k, P_AST_SIGN]  # the st point must lie in front of the camera
    lo = -0.5
    hi = W - 0.5
    a, b = _lin(P, k, P_AUV + 6, y)
    au, bu = a, b
    lo, hi = _clip(lo, hi, sig_u * a, sig_u * b)
    a, b = _lin(P, k, P_AST + 6, y)
    as_, bs = a, b
    lo, hi = _clip(lo, hi, sig_s * a, sig_s * b)
    a, b = _lin(P, k, P_G, y)
    lo, hi = _clip(lo, hi, sig_u * sig_s * a, sig_u * sig_s * b)
    for e in range(4):
        a, b = _lin(P, k, P_EUV + 3 * e, y)
        lo, hi = _clip(lo, hi, sig_u * (a + EDGE_EPS * au), sig_u * (b + EDGE_EPS * bu))
        a, b = _lin(P, k, P_EST + 3 * e, y)
        lo, hi = _clip(lo, hi, sig_s * (a + EDGE_EPS * as_), sig_s * (b + EDGE_EPS * bs))
    if hi < lo:
        return 0, -1
    x0 = math.ceil(lo)
    x1 = math.floor(hi)
    if x0 < 0:
        x0 = 0
    if x1 > W - 1:
        x1 = W - 1
    return x0, x1


@nb.njit(cache=True)
def _margin(P: np.ndarray, k: int, x: float, y: float) -> float:
    """Smallest edge margin over both quadrilaterals, in texture units."""
    hu = P[k, P_AUV + 6] * x + P[k, P_AUV + 7] * y + P[k, P_AUV + 8]
    hs = P[k, P_AST + 6] * x + P[k, P_AST + 7] * y + P[k, P_AST + 8]
    m = 1e300
    for e in range(4):
        du = (P[k, P_EUV + 3 * e] * x + P[k, P_EUV + 3 * e + 1] * y + P[k, P_EUV + 3 * e + 2]) / hu
        ds = (P[k, P_EST + 3 * e] * x + P[k, P_EST + 3 * e + 1] * y + P[k, P_EST + 3 * e + 2]) / hs
        m = min(m, du, ds)
    return m


@nb.njit(parallel=True, cache=True)
def render_camera_kernel(
    src: Any,
    P: np.ndarray,
    out: np.ndarray,
    mode: int,
    disparity: float,
    aperture: int,
    background: np.ndarray,
    coverage: np.ndarray,
    dbuf: np.ndarray,
    dmeta: np.ndarray,
    missing: np.ndarray,
) -> None:
    """Render every pixel of ``out`` (H, W, 3); ``coverage[y, x]`` gets the slab index used
    (or -1 for background). Where slabs overlap, a pixel uses the slab whose ray lies
    deepest inside both quadrilaterals (largest minimum edge margin, texture units).
    ``dbuf``, ``dmeta``, ``missing``: the depth of mode 3 (see ``_depth_sample``)."""
    H, W = out.shape[0], out.shape[1]
    K = P.shape[0]
    # Pinhole aperture, focal plane on st: specialised integer paths per mode.
    fast = mode if (aperture <= 1 and disparity == 0.0) else -1
    if mode == 3:
        fast = 3
    for y in nb.prange(H):
        acc = np.zeros(3, dtype=np.float32)
        owner = coverage[y]
        owner[:] = -1
        fy = float(y)
        for k in range(K):
            if P[k, P_CULLED] != 0.0:
                continue
            for sig_u in (1.0, -1.0):
                x0, x1 = _row_interval(P, k, fy, sig_u, W)
                for x in range(x0, x1 + 1):
                    j = owner[x]
                    if j < 0 or _margin(P, k, x, fy) > _margin(P, j, x, fy):
                        owner[x] = k
        x_run = 0
        while x_run < W:
            # Runs of pixels drawn from one slab share their parameters: load them once.
            k = owner[x_run]
            x_end = x_run + 1
            while x_end < W and owner[x_end] == k:
                x_end += 1
            if k < 0:
                for x in range(x_run, x_end):
                    out[y, x, 0] = background[0]
                    out[y, x, 1] = background[1]
                    out[y, x, 2] = background[2]
                x_run = x_end
                continue
            a0, a2 = P[k, P_AUV], P[k, P_AUV + 2] + P[k, P_AUV + 1] * fy
            a3, a5 = P[k, P_AUV + 3], P[k, P_AUV + 5] + P[k, P_AUV + 4] * fy
            a6, a8 = P[k, P_AUV + 6], P[k, P_AUV + 8] + P[k, P_AUV + 7] * fy
            b0, b2 = P[k, P_AST], P[k, P_AST + 2] + P[k, P_AST + 1] * fy
            b3, b5 = P[k, P_AST + 3], P[k, P_AST + 5] + P[k, P_AST + 4] * fy
            b6, b8 = P[k, P_AST + 6], P[k, P_AST + 8] + P[k, P_AST + 7] * fy
            nu = int(P[k, P_N])
            nv = int(P[k, P_N + 1])
            ns = int(P[k, P_N + 2])
            nt = int(P[k, P_N + 3])
            for x in range(x_run, x_end):
                fx = float(x)
                inv_u = 1.0 / (a6 * fx + a8)
                inv_s = 1.0 / (b6 * fx + b8)
                # Rows 0-1 of the maps give continuous sample indices (see slab_params).
                fu = (a0 * fx + a2) * inv_u
                fv = (a3 * fx + a5) * inv_u
                fc = (b0 * fx + b2) * inv_s
                fr = (b3 * fx + b5) * inv_s
                if fast == 2:
                    p = _uvst_fast(src, k, fu, fv, fc, fr, nu, nv, ns, nt)
                elif fast == 1:
                    p = _uv_fast(src, k, fu, fv, fc, fr, nu, nv, ns, nt)
                elif fast == 0:
                    p = _nearest_fast(src, k, fu, fv, fc, fr, nu, nv, ns, nt)
                elif fast == 3:
                    _depth_sample(src, P, dbuf, dmeta, missing, k, fu, fv, fc, fr, disparity, acc)
                    _store(out, y, x, acc)
                    continue
                else:
                    _sample(src, P, k, fu, fv, fc, fr, mode, disparity, aperture, acc)
                    _store(out, y, x, acc)
                    continue
                _store_packed(out, y, x, p)
            x_run = x_end


@nb.njit(parallel=True, cache=True)
def render_grid_kernel(
    src: Any,
    P: np.ndarray,
    k: int,
    fu: float,
    fv: float,
    out: np.ndarray,
    mode: int,
    disparity: float,
    aperture: int,
    dbuf: np.ndarray,
    dmeta: np.ndarray,
    missing: np.ndarray,
) -> None:
    """The view from uv grid position (fu, fv) of slab ``k``, sampled on its st grid:
    output pixel (row, col) is st sample (col, row)."""
    H, W = out.shape[0], out.shape[1]
    for r in nb.prange(H):
        acc = np.zeros(3, dtype=np.float32)
        for c in range(W):
            if mode == 3:
                _depth_sample(src, P, dbuf, dmeta, missing, k, fu, fv, float(c), float(r), disparity, acc)
            else:
                _sample(src, P, k, fu, fv, float(c), float(r), mode, disparity, aperture, acc)
            _store(out, r, c, acc)
