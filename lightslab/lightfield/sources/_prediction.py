"""Disparity-compensated view prediction for predictive VQ (O(1) per sample).

Model
-----
Every view ``(iv, iu)`` of a slab is predicted from one of a few *reference views* (decoded
images of chosen views), shifted along the focal direction: for a disparity ``d`` (st
pixels per uv step, positive beyond the st plane as in the renderer's refocus)

    pred(iv, iu, row, col) = ref(row - g_row * d * (iv - rv), col - g_col * d * (iu - ru))

with ``(rv, ru)`` the reference's uv index and ``(g_col, g_row)`` the slab's disparity
signs (:meth:`LightSlab.disparity_signs`). The reference is read bilinearly at quarter-pixel
precision (shifts are rounded to quarters, positions clamped to the image), in integers,
so the encoder and every decoder compute exactly the same prediction. With ``phase_step``
2 (half pixels) or 4 (whole pixels) each shift, in quarter pixels, is then rounded to a
multiple of the step, ``(q + step // 2) // step * step`` (floor division): fewer sub-pixel
phases, so a decoder can hold every phase of every reference prefiltered (below).

The choice of reference and disparity is constant over *blocks*: ``block_uv x block_uv``
views times ``block_st x block_st`` st pixels (both powers of two). ``entries[k]`` holds,
per block ``(iv >> log2 block_uv, iu >> .., row >> log2 block_st, col >> ..)``, the value
``ref << 8 | d_index`` with ``d = (d_index - d_zero) / 4`` and ``d_zero = (n_disp - 1) // 2``.

A predictive VQ sample is ``clamp(pred + sum of the residual stages' codeword samples)``
(see :mod:`._vq`). Memory after loading: the decoded reference images plus the entry grids.

Warped form (what the renderer and random access read)
------------------------------------------------------
Inside one block a view's shift is constant, so its prediction is one *phase image* (the
reference bilinearly resampled at one sub-pixel phase) read at a constant integer offset.
:meth:`ViewPrediction.warp_parts` builds, at load, a *region* of each (reference, phase)
image that some block reads: the rows and columns those blocks read, positions outside the
reference clamped to its edge (exactly the clamped model above), all of one slab's regions
``W`` pixels wide. Plus one pointer per view and st block, so a prediction is two loads:
``ph[ptr[iv, iu, row >> lb, col >> lb] + row * W + col]``. Memory: 8 bytes per region
pixel (at most ``(4 / phase_step)**2`` images per reference, usually far smaller than
whole padded images, since the largest shifts occur in few blocks), plus 4 bytes per view
and st block.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numba as nb
import numpy as np
from numpy.typing import NDArray

from .._quad import GeometryError
from .._slab import LightSlab
from ._lanes import LANE_ONES

QUARTER = 4  # sub-pixel steps per st pixel
PHASE_STEPS = (1, 2, 4)  # quarter, half or whole pixels
MAX_REFS = 256
MAX_DISP = 256
_MASK12 = np.uint64(0xFFF | (0xFFF << 16) | (0xFFF << 32))


@dataclass(frozen=True)
class ViewPrediction:
    """Per slab ``k``: ``refs[k]`` (R, NT, NS, 3) uint8 decoded reference images,
    ``ref_uv[k]`` (R, 2) their ``(iv, iu)``, ``entries[k]`` the block grid (uint16, see the
    module docstring). ``n_disp`` disparities ``(i - d_zero) / 4``, ``i < n_disp``."""

    refs: list[NDArray[np.uint8]]
    ref_uv: list[NDArray[np.int64]]
    entries: list[NDArray[np.uint16]]
    block_uv: int
    block_st: int
    n_disp: int
    phase_step: int = 1

    @property
    def d_zero(self) -> int:
        return (self.n_disp - 1) // 2

    def grid_shape(self, slab: LightSlab) -> tuple[int, int, int, int]:
        return block_grid_shape(slab.shape, self.block_uv, self.block_st)

    def validate(self, slabs: list[LightSlab]) -> None:
        for name, b in (("block_uv", self.block_uv), ("block_st", self.block_st)):
            if b < 1 or b & (b - 1):
                raise GeometryError(f"prediction {name} must be a power of two, got {b}")
        if self.phase_step not in PHASE_STEPS:
            raise GeometryError(f"prediction phase_step must be one of {PHASE_STEPS}, got "
                                f"{self.phase_step}")
        if not 1 <= self.n_disp <= MAX_DISP:
            raise GeometryError(f"prediction: n_disp must lie in 1..{MAX_DISP}, got {self.n_disp}")
        if not len(self.refs) == len(self.ref_uv) == len(self.entries) == len(slabs):
            raise GeometryError("prediction: one set of references and entries per slab needed")
        for k, slab in enumerate(slabs):
            nv, nu, nt, ns = slab.shape
            refs, uv, ent = self.refs[k], self.ref_uv[k], self.entries[k]
            if refs.ndim != 4 or refs.shape[1:] != (nt, ns, 3) or not 1 <= refs.shape[0] <= MAX_REFS:
                raise GeometryError(f"{slab.name}: reference images {refs.shape}, expected "
                                    f"(1..{MAX_REFS}, {nt}, {ns}, 3)")
            if uv.shape != (refs.shape[0], 2) or uv.min() < 0 or (uv[:, 0] >= nv).any() or (
                    uv[:, 1] >= nu).any():
                raise GeometryError(f"{slab.name}: reference uv indices invalid: {uv.tolist()}")
            if tuple(ent.shape) != self.grid_shape(slab):
                raise GeometryError(f"{slab.name}: prediction entries {ent.shape}, expected "
                                    f"{self.grid_shape(slab)}")
            if ent.size and (int((ent >> 8).max()) >= refs.shape[0]
                             or int((ent & 0xFF).max()) >= self.n_disp):
                raise GeometryError(f"{slab.name}: prediction entry beyond its references "
                                    "or disparities")

    def numba_parts(self, slabs: list[LightSlab]) -> tuple[Any, ...]:
        """``(lanes, ent, tab, pm)`` read by :func:`pred_lanes`.

        ``lanes``: every reference image packed as uint32 ``r | g << 8 | b << 16``, row-major
        with one replicated row and column of padding, ``(NT + 1, NS + 1)``, slab by slab
        (half the cache footprint of 16-bit lanes; spread when read); ``tab``:
        per slab, the quarter-pixel shifts ``(R, n_disp, NV)`` along rows then ``(R, n_disp,
        NU)`` along columns, per (reference, disparity, view), so a fetch needs no
        reference coordinates; ``pm[k] = (ent_off, NUb, NTb, NSb, log2 block_uv, log2
        block_st, lanes_off, row_tab, col_tab, NV, NU, NT, NS, n_disp)``.
        """
        lanes_parts, tab_parts, ent_parts = [], [], []
        pmeta = np.zeros((len(slabs), 14), dtype=np.int64)
        lane_off = tab_off = ent_off = 0
        lbu = self.block_uv.bit_length() - 1
        lbs = self.block_st.bit_length() - 1
        for k, slab in enumerate(slabs):
            nv, nu, nt, ns = slab.shape
            g_col, g_row = slab.disparity_signs()
            rows_t, cols_t = shift_tables(self.n_disp, self.ref_uv[k], nv, nu, g_row, g_col,
                                          self.phase_step)
            # one replicated row and column of padding (see pred_at)
            r = np.pad(self.refs[k], ((0, 0), (0, 1), (0, 1), (0, 0)), mode="edge").astype(
                np.uint32)
            lanes = r[..., 0] | (r[..., 1] << np.uint32(8)) | (r[..., 2] << np.uint32(16))
            lanes_parts.append(lanes.reshape(-1))
            _, NUb, NTb, NSb = self.grid_shape(slab)
            pmeta[k] = (ent_off, NUb, NTb, NSb, lbu, lbs, lane_off, tab_off,
                        tab_off + rows_t.size, nv, nu, nt, ns, self.n_disp)
            lane_off += lanes.size
            tab_parts += [rows_t.ravel(), cols_t.ravel()]
            tab_off += rows_t.size + cols_t.size
            ent_parts.append(np.ascontiguousarray(self.entries[k], np.uint16).ravel())
            ent_off += ent_parts[-1].size
        return (
            np.concatenate(lanes_parts),
            np.concatenate(ent_parts),
            np.concatenate(tab_parts).astype(np.int64),
            pmeta,
        )

    def _block_shifts(self, slab: LightSlab, k: int) -> tuple[Any, Any, Any]:
        """Per view and st block of slab ``k``: the reference and the row and column
        shifts (quarter pixels)."""
        nv, nu = slab.shape[:2]
        g_col, g_row = slab.disparity_signs()
        rows_t, cols_t = shift_tables(self.n_disp, self.ref_uv[k], nv, nu, g_row, g_col,
                                      self.phase_step)
        _, _, NTb, NSb = self.grid_shape(slab)
        iv = np.arange(nv)[:, None, None, None]
        iu = np.arange(nu)[None, :, None, None]
        bu = self.block_uv
        e = self.entries[k].astype(np.int64)[iv // bu, iu // bu, np.arange(NTb)[:, None],
                                             np.arange(NSb)[None, :]]
        r, di = e >> 8, e & 0xFF
        return r, rows_t[r, di, iv], cols_t[r, di, iu]

    def _warp_layout(self, slab: LightSlab, k: int) -> _WarpLayout:
        """Which (reference, phase) regions slab ``k``'s blocks read, and where in them."""
        r, sq_r, sq_c = self._block_shifts(slab, k)
        nt, ns = slab.shape[2:]
        n_side = QUARTER // self.phase_step
        b = self.block_st
        # pixel (row, col) of a block reads reference pixel (row + fy, col + fx) at phase
        # ((-sq_r) & 3, (-sq_c) & 3) quarter pixels: fy, fx the whole-pixel parts
        fy, fx = (-sq_r) >> 2, (-sq_c) >> 2
        key = r * n_side**2 + (((-sq_r) & 3) // self.phase_step) * n_side + (
            ((-sq_c) & 3) // self.phase_step)
        row0 = np.arange(sq_r.shape[2])[:, None] * b
        col0 = np.arange(sq_r.shape[3])[None, :] * b
        spans = (fy + row0, fy + np.minimum(row0 + b, nt) - 1, fx + col0,
                 fx + np.minimum(col0 + b, ns) - 1)
        pairs, inv = np.unique(key.ravel(), return_inverse=True)
        y0, y1, x0, x1 = (np.full(len(pairs), lim, np.int64) for lim in (
            np.iinfo(np.int64).max, np.iinfo(np.int64).min) * 2)
        np.minimum.at(y0, inv, spans[0].ravel())
        np.maximum.at(y1, inv, spans[1].ravel())
        np.minimum.at(x0, inv, spans[2].ravel())
        np.maximum.at(x1, inv, spans[3].ravel())
        width = int((x1 - x0).max()) + 1
        start = np.concatenate([[0], np.cumsum((y1 - y0 + 1) * width)])
        # offset of block pixel (0, 0) inside this slab's regions; row * W + col is added
        ptr = (start[inv] + (fy.ravel() - y0[inv]) * width + fx.ravel() - x0[inv]).reshape(
            r.shape)
        return _WarpLayout(pairs, y0, y1, x0, width, start, ptr)

    def warp_nbytes(self, slabs: list[LightSlab]) -> int:
        """Bytes :meth:`warp_parts` would allocate (phase regions and pointers)."""
        return _warp_nbytes([self._warp_layout(slab, k) for k, slab in enumerate(slabs)])

    def warp_parts(self, slabs: list[LightSlab],
                   budget_bytes: int | None = None) -> tuple[Any, ...] | None:
        """``(ph, ptr, pw)`` read by :func:`warp_lanes` (the module docstring's warped form),
        or None when they would take more than ``budget_bytes`` or outgrow 32-bit pointers.

        ``ph``: every slab's phase regions (:func:`phase_regions`), flat uint64, after a
        margin that keeps every pointer non-negative; ``ptr``: per slab ``(NV, NU, NTb,
        NSb)`` uint32 offsets into ``ph`` of the pixel ``(0, 0)`` of each view's st block;
        ``pw[k] = (ptr_off, NU, NTb, NSb, W, log2 block_st)``."""
        layouts = [self._warp_layout(slab, k) for k, slab in enumerate(slabs)]
        if budget_bytes is not None and _warp_nbytes(layouts) > budget_bytes:
            return None
        margin = _margin(layouts)
        n_ph = margin + sum(lay.size for lay in layouts)
        if n_ph >= 1 << 32:
            return None
        ph = np.zeros(n_ph, np.uint64)
        ptr_parts = []
        pw = np.zeros((len(slabs), 6), dtype=np.int64)
        ph_off, ptr_off = margin, 0
        n_side = QUARTER // self.phase_step
        for k, (slab, lay) in enumerate(zip(slabs, layouts, strict=True)):
            _, _, NTb, NSb = self.grid_shape(slab)
            ref, phase = np.divmod(lay.pairs, n_side**2)
            regions = np.stack([ref, (phase // n_side) * self.phase_step,
                                (phase % n_side) * self.phase_step, lay.y0, lay.y1, lay.x0,
                                ph_off + lay.start[:-1]], axis=1).astype(np.int64)
            phase_regions(np.ascontiguousarray(self.refs[k]), regions, lay.width, ph)
            ph_off += lay.size
            ptr_parts.append(np.ascontiguousarray(lay.ptr + ph_off - lay.size,
                                                  dtype=np.uint32).reshape(-1))
            pw[k] = (ptr_off, slab.shape[1], NTb, NSb, lay.width, self.block_st.bit_length() - 1)
            ptr_off += ptr_parts[-1].size
        return ph, np.concatenate(ptr_parts), pw


@dataclass(frozen=True)
class _WarpLayout:
    """One slab's phase regions: ``pairs`` the (reference, phase) keys ``ref * n_phases +
    phase``, region ``j`` reference rows ``y0[j]..y1[j]`` and columns ``x0[j]`` on, ``width``
    wide, starting at pixel ``start[j]`` (``start[-1]``: the slab's size); ``ptr`` per view
    and st block, relative to the slab's first region (negative where a block's pixel
    (0, 0) lies before it)."""

    pairs: NDArray[np.int64]
    y0: NDArray[np.int64]
    y1: NDArray[np.int64]
    x0: NDArray[np.int64]
    width: int
    start: NDArray[np.int64]
    ptr: NDArray[np.int64]

    @property
    def size(self) -> int:
        return int(self.start[-1])


def _margin(layouts: list[_WarpLayout]) -> int:
    """Pixels before the first region that keep every slab's pointers non-negative."""
    off, low = 0, 0
    for lay in layouts:
        low = min(low, off + int(lay.ptr.min()) if lay.ptr.size else 0)
        off += lay.size
    return -low


def _warp_nbytes(layouts: list[_WarpLayout]) -> int:
    return 8 * (_margin(layouts) + sum(lay.size for lay in layouts)) + 4 * sum(
        lay.ptr.size for lay in layouts)


def block_grid_shape(shape: tuple[int, int, int, int], block_uv: int,
                     block_st: int) -> tuple[int, int, int, int]:
    nv, nu, nt, ns = shape
    return (-(-nv // block_uv), -(-nu // block_uv), -(-nt // block_st), -(-ns // block_st))


def shift_tables(n_disp: int, ref_uv: NDArray[np.int64], nv: int, nu: int, g_row: float,
                 g_col: float, phase_step: int = 1) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """Quarter-pixel shifts ``(R, n_disp, NV)`` along rows, ``g_row * (i - d_zero) * (iv -
    rv)``, and ``(R, n_disp, NU)`` along columns, per reference, disparity and view, each
    rounded to a multiple of ``phase_step`` (see the module docstring)."""
    dq = np.arange(n_disp, dtype=np.int64) - (n_disp - 1) // 2  # quarter pixels per uv step
    dv = np.arange(nv, dtype=np.int64)[None, :] - ref_uv[:, :1]  # (R, NV)
    du = np.arange(nu, dtype=np.int64)[None, :] - ref_uv[:, 1:2]
    rows = int(g_row) * dq[None, :, None] * dv[:, None, :]
    cols = int(g_col) * dq[None, :, None] * du[:, None, :]
    h = phase_step // 2
    rows = (rows + h) // phase_step * phase_step
    cols = (cols + h) // phase_step * phase_step
    return rows.astype(np.int64), cols.astype(np.int64)


@nb.njit(parallel=True, cache=True)
def phase_regions(refs: Any, regions: Any, width: int, ph: Any) -> None:
    """Fill ``ph`` with phase regions: region ``j``, ``regions[j] = (ref, fy, fx, y0, y1,
    x0, offset)``, is reference ``refs[ref]`` (NT, NS, 3) read bilinearly at rows ``y0..y1``
    and ``width`` columns from ``x0``, plus phase ``(fy, fx)`` quarter pixels, row-major
    from ``ph[offset]``, as lanes ``r | g << 16 | b << 32`` (what the renderer blends, so
    no spreading per fetch). Positions outside the reference read its edge, rounded
    exactly as :func:`pred_at` rounds."""
    nt, ns = refs.shape[1], refs.shape[2]
    for j in nb.prange(regions.shape[0]):
        r, fy, fx, y0, y1, x0, off = regions[j]
        for i in range(y1 - y0 + 1):
            ya, yb = min(max(y0 + i, 0), nt - 1), min(max(y0 + i + 1, 0), nt - 1)
            for c in range(width):
                xa, xb = min(max(x0 + c, 0), ns - 1), min(max(x0 + c + 1, 0), ns - 1)
                v = np.uint64(0)
                for ch in range(3):
                    top = np.int64(refs[r, ya, xa, ch]) * (4 - fx) + np.int64(
                        refs[r, ya, xb, ch]) * fx
                    bot = np.int64(refs[r, yb, xa, ch]) * (4 - fx) + np.int64(
                        refs[r, yb, xb, ch]) * fx
                    v |= np.uint64((top * (4 - fy) + bot * fy + 8) >> 4) << np.uint64(16 * ch)
                ph[off + i * width + c] = v


@nb.njit(inline="always", cache=True)
def pred_at(lanes: Any, tab: Any, pm: Any, k: int, r: Any, di: Any,
            iv: int, iu: int, row: int, col: int) -> np.uint64:
    """Prediction lanes of sample (iv, iu, row, col) of slab ``k`` from its reference ``r``
    at disparity index ``di`` (see the module docstring)."""
    # unsigned subscripts (all are >= 0): no negative-index wraparound tests on this path
    kk = np.uint64(k)
    nt = pm[kk, 11]
    ns = pm[kk, 12]
    rd = r * pm[kk, 13] + di
    sq_r = tab[np.uint64(pm[kk, 7] + rd * pm[kk, 9] + iv)]
    sq_c = tab[np.uint64(pm[kk, 8] + rd * pm[kk, 10] + iu)]
    # clamping the position (not the four taps) is the same model: at a clamped edge the
    # fraction is 0, and the far tap reads the replicated pad row/column with weight 0
    y = min(max(row * 4 - sq_r, 0), 4 * (nt - 1))
    x = min(max(col * 4 - sq_c, 0), 4 * (ns - 1))
    fy = y & 3
    fx = x & 3
    w = ns + 1  # padded row stride
    p00 = pm[kk, 6] + r * (nt + 1) * w + (y >> 2) * w + (x >> 2)
    wx1 = np.uint64(fx)
    wx0 = np.uint64(4 - fx)
    top = _spread(lanes[np.uint64(p00)]) * wx0 + _spread(lanes[np.uint64(p00 + 1)]) * wx1
    bot = _spread(lanes[np.uint64(p00 + w)]) * wx0 + _spread(lanes[np.uint64(p00 + w + 1)]) * wx1
    acc = top * np.uint64(4 - fy) + bot * np.uint64(fy)
    return ((acc + np.uint64(8) * LANE_ONES) >> np.uint64(4)) & _MASK12


@nb.njit(inline="always", cache=True)
def warp_lanes(ph: Any, ptr: Any, pw: Any, k: int, iv: int, iu: int, row: int,
               col: int) -> np.uint64:
    """Prediction lanes ``r | g << 16 | b << 32`` from the warped form: two loads, the
    same values as :func:`pred_lanes`."""
    kk = np.uint64(k)
    lb = pw[kk, 5]
    blk = pw[kk, 0] + ((iv * pw[kk, 1] + iu) * pw[kk, 2] + (row >> lb)) * pw[kk, 3] + (col >> lb)
    return ph[np.uint64(np.int64(ptr[np.uint64(blk)]) + row * pw[kk, 4] + col)]


@nb.njit(inline="always", cache=True)
def _spread(p: Any) -> np.uint64:
    v = np.uint64(p)
    return (v & np.uint64(0xFF)) | ((v & np.uint64(0xFF00)) << np.uint64(8)) | (
        (v & np.uint64(0xFF0000)) << np.uint64(16))


# Left to LLVM to inline: the renderer has many fetch call sites, and a numba-level copy
# at each grows its kernels' IR (render time measured the same either way).
@nb.njit(cache=True)
def pred_lanes(lanes: Any, ent: Any, tab: Any, pm: Any, k: int, iv: int, iu: int,
               row: int, col: int) -> np.uint64:
    """Prediction lanes ``r | g << 16 | b << 32`` of one sample (entry lookup, then
    :func:`pred_at`)."""
    kk = np.uint64(k)
    lbu = pm[kk, 4]
    lbs = pm[kk, 5]
    e = np.int64(ent[np.uint64(pm[kk, 0] + (((iv >> lbu) * pm[kk, 1] + (iu >> lbu)) * pm[kk, 2]
                                           + (row >> lbs)) * pm[kk, 3] + (col >> lbs))])
    return pred_at(lanes, tab, pm, k, e >> 8, e & 0xFF, iv, iu, row, col)


@nb.njit(parallel=True, cache=True)
def predict_slab(lanes: Any, ent: Any, tab: Any, pm: Any, k: int) -> Any:
    """Every sample's prediction of slab ``k``: (NV, NU, NT, NS, 3) int16."""
    nv, nu, nt, ns = pm[k, 9], pm[k, 10], pm[k, 11], pm[k, 12]
    out = np.empty((nv, nu, nt, ns, 3), dtype=np.int16)
    for i in nb.prange(nv * nu):
        iv = i // nu
        iu = i % nu
        for r in range(nt):
            for c in range(ns):
                p = pred_lanes(lanes, ent, tab, pm, k, iv, iu, r, c)
                out[iv, iu, r, c, 0] = p & 0xFFFF
                out[iv, iu, r, c, 1] = (p >> 16) & 0xFFFF
                out[iv, iu, r, c, 2] = (p >> 32) & 0xFFFF
    return out


@nb.njit(parallel=True, cache=True)
def search_entries(a: Any, lanes: Any, tab: Any, pm: Any, k: int, cands: Any) -> Any:
    """Encoder side: per block, the candidate entry (``ref << 8 | d_index``, local ref
    numbering) with the least squared error over the block's samples of ``a`` (NV, NU,
    NT, NS, 3) uint8. ``cands[(bv * NUb + bu)]`` lists candidates, -1 padded, in order of
    preference (the first of equal errors wins)."""
    nv, nu, nt, ns = pm[k, 9], pm[k, 10], pm[k, 11], pm[k, 12]
    NUb, NTb, NSb = pm[k, 1], pm[k, 2], pm[k, 3]
    bu_n = np.int64(1) << pm[k, 4]
    bs_n = np.int64(1) << pm[k, 5]
    NVb = -(-nv // bu_n)
    out = np.zeros((NVb, NUb, NTb, NSb), dtype=np.uint16)
    for i in nb.prange(NVb * NUb * NTb):
        bv = i // (NUb * NTb)
        bu = (i // NTb) % NUb
        tb = i % NTb
        bb = bv * NUb + bu
        for sb in range(NSb):
            best = np.int64(-1)
            best_e = np.int64(1) << 62
            for ci in range(cands.shape[1]):
                e_c = cands[bb, ci]  # scalar reads: no row views in a parallel loop
                if e_c < 0:
                    break
                rr = e_c >> 8
                di = e_c & 0xFF
                sse = np.int64(0)
                for iv in range(bv * bu_n, min(nv, (bv + 1) * bu_n)):
                    for iu in range(bu * bu_n, min(nu, (bu + 1) * bu_n)):
                        for r in range(tb * bs_n, min(nt, (tb + 1) * bs_n)):
                            for c in range(sb * bs_n, min(ns, (sb + 1) * bs_n)):
                                p = pred_at(lanes, tab, pm, k, rr, di, iv, iu, r, c)
                                d0 = np.int64(p & 0xFFFF) - np.int64(a[iv, iu, r, c, 0])
                                d1 = np.int64((p >> 16) & 0xFFFF) - np.int64(a[iv, iu, r, c, 1])
                                d2 = np.int64((p >> 32) & 0xFFFF) - np.int64(a[iv, iu, r, c, 2])
                                sse += d0 * d0 + d1 * d1 + d2 * d2
                    if sse >= best_e:  # already worse: skip the block's other views
                        break
                if sse < best_e:
                    best_e = sse
                    best = e_c
            out[bv, bu, tb, sb] = best
    return out
