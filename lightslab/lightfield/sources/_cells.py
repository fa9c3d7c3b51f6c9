"""The cell form of predictive VQ: one residual stage on unsheared power-of-two tiles
read with the warped prediction (:meth:`~._prediction.ViewPrediction.warp_parts`) in three
loads and two adds.

A *cell* is ``ct x cs`` st samples of one view, ``ct = min(block_st, T)`` (likewise
``cs``), so both the prediction's block and the residual's tile are constant over it.
``cell[k][iv, iu, rc, sc] = ptr | base << 32``: ``ptr`` the view's phase-image pointer for
that block, ``base`` the codebook offset of the tile's codeword plus the view's offset
inside the tile. Codewords are signed lanes ``r + g * 2**16 + b * 2**32`` added to the
prediction with no clamp; the few cells where ``pred + cw`` leaves 0..255 read private
codewords built at load (:func:`_cell_fixups`).
"""

from __future__ import annotations

from typing import Any

import numba as nb
import numpy as np

from .._slab import LightSlab
from ._lanes import LANE_ONES, lanes_to_packed
from ._prediction import ViewPrediction
from ._stage import VQStage

# modules whose njit helpers these fetches inline (folded into the kernel cache key)
_NUMBA_DEPS = ("lightslab.lightfield.sources._lanes",)

M32 = np.uint64(0xFFFFFFFF)
_CELL_BIAS = np.uint64(256) * LANE_ONES  # 256 in each lane: pred + cw + 256 lies in 1..766


@nb.njit(inline="always", cache=True)
def _clamp_cell(s: np.uint64) -> np.uint64:
    """Lanes ``pred + cw + 256`` (each in 1..766) -> ``clamp(pred + cw, 0, 255)``: bit 8
    of a lane says ``>= 0``, bit 9 says ``> 255``. Used at load, to find and fix the cells
    that need a clamp (:func:`_cell_fixups`)."""
    b8 = (s >> np.uint64(8)) & LANE_ONES
    b9 = (s >> np.uint64(9)) & LANE_ONES
    return (s & (b8 * np.uint64(0xFF))) | (b9 * np.uint64(0xFF))


@nb.njit(inline="always", cache=True)
def cell_offset(cm: Any, kk: Any, row: int, col: int) -> np.uint64:
    """What sample ``(row, col)`` adds to its cell word: the codeword's offset inside the
    tile's view (high half) and ``row * W + col`` into the phase image (low half). The low
    half never carries: a phase pointer plus its offset indexes ``ph``, below 2**32. It
    depends on (row, col) alone, so the renderer's four views share it."""
    return np.uint64(((((row & cm[kk, 7]) << cm[kk, 8]) | (col & cm[kk, 9])) << 32)
                     | (row * cm[kk, 6] + col))


@nb.njit(inline="always", cache=True)
def cell_index(cm: Any, kk: Any, iv: int, iu: int, row: int, col: int) -> np.uint64:
    # view part and st part apart: the renderer's four views share the st part
    return np.uint64(cm[kk, 0] + (iv * cm[kk, 1] + iu) * cm[kk, 10]
                     + ((row >> cm[kk, 4]) * cm[kk, 3] + (col >> cm[kk, 5])))


@nb.njit(inline="always", cache=True)
def fetch_vqpc_lanes(src: tuple[Any, ...], k: int, iv: int, iu: int, row: int,
                     col: int) -> np.uint64:
    """Predictive VQ, one residual stage on unsheared power-of-two tiles, from *cells*
    (:func:`build_cells`): one uint64 per view and st cell holds both the
    phase-image pointer (low 32 bits) and the residual codeword's base (high 32 bits), so
    a fetch is three loads (cell, phase pixel, codeword) and two adds, with no clamp:
    codewords are signed lanes ``r + g * 2**16 + b * 2**32`` (int64 arithmetic), whose sum
    with a prediction is the sample's lanes exactly wherever ``pred + cw`` stays in 0..255;
    the few cells where it leaves that range point at private codewords instead, built at
    load (:func:`_cell_fixups`). ``src = (cell, cb, cm, ph)``, ``cm[k] = (cell_off, NU,
    NTc, NSc, log2 ct, log2 cs, W, T - 1, log2 S, S - 1, NTc * NSc)``."""
    cell, cb, cm, ph = src
    kk = np.uint64(k)
    a = cell[cell_index(cm, kk, iv, iu, row, col)] + cell_offset(cm, kk, row, col)
    return ph[a & M32] + cb[a >> np.uint64(32)]


@nb.njit(inline="always", cache=True)
def fetch_vqpc22_lanes(src: tuple[Any, ...], k: int, iv: int, iu: int, row: int,
                       col: int) -> np.uint64:
    """:func:`fetch_vqpc_lanes` for 2 x 2 st cells and tiles (the usual 2x2x2x2 and
    4x4x2x2 residual tiles on blocks of 2 or more st pixels): constant shifts and masks."""
    cell, cb, cm, ph = src
    kk = np.uint64(k)
    ci = cm[kk, 0] + (iv * cm[kk, 1] + iu) * cm[kk, 10] + ((row >> 1) * cm[kk, 3] + (col >> 1))
    x = np.uint64((((row & 1) << 1 | (col & 1)) << 32) | (row * cm[kk, 6] + col))
    a = cell[np.uint64(ci)] + x
    return ph[a & M32] + cb[a >> np.uint64(32)]


@nb.njit(parallel=True, cache=True)
def _cell_fixups(cell: Any, cb: Any, cm: Any, ph: Any, dims: Any, slot: Any, fix: Any,
                 n_view: int) -> Any:
    """The cells some of whose samples need a clamp (``pred + cw`` outside 0..255 in a
    lane): with ``slot`` empty, a flag per cell; else, for each cell with ``slot[ci] >=
    0``, its private codeword ``fix[slot * n_view + offset] = clamp(pred + cw) - pred``
    (signed lanes) for every sample it covers, and the cell pointed at it (the codeword
    base ``len(cb) + slot * n_view``)."""
    flag = np.zeros(cell.shape[0] if slot.shape[0] == 0 else 0, np.bool_)
    base = cb.shape[0]
    for k in range(dims.shape[0]):
        nv, nu, nt, ns = dims[k, 0], dims[k, 1], dims[k, 2], dims[k, 3]
        kk = np.uint64(k)
        ct, cs = 1 << cm[k, 4], 1 << cm[k, 5]
        for iv in nb.prange(nv):
            for iu in range(nu):
                for rc in range(cm[k, 2]):
                    for sc in range(cm[k, 3]):
                        ci = cell_index(cm, kk, iv, iu, rc * ct, sc * cs)
                        if slot.shape[0] and slot[ci] < 0:
                            continue
                        w = cell[ci]
                        bad = np.uint64(0)
                        for r in range(rc * ct, min(nt, rc * ct + ct)):
                            for c in range(sc * cs, min(ns, sc * cs + cs)):
                                a = w + cell_offset(cm, kk, r, c)
                                pred = ph[a & M32]
                                s = pred + cb[a >> np.uint64(32)] + _CELL_BIAS
                                bad |= (~s >> np.uint64(8)) | (s >> np.uint64(9))
                                if slot.shape[0]:
                                    j = slot[ci] * n_view + np.int64(a >> np.uint64(32)) - np.int64(
                                        w >> np.uint64(32))
                                    fix[j] = _clamp_cell(s) - pred
                        if slot.shape[0]:
                            cell[ci] = (w & M32) | (np.uint64(base + slot[ci] * n_view)
                                                     << np.uint64(32))
                        else:
                            flag[ci] = (bad & LANE_ONES) != 0
    return flag


@nb.njit(inline="always", cache=True)
def fetch_vqpc22(src: tuple[Any, ...], k: int, iv: int, iu: int, row: int,
                 col: int) -> np.uint32:
    return lanes_to_packed(fetch_vqpc22_lanes(src, k, iv, iu, row, col))


@nb.njit(inline="always", cache=True)
def fetch_vqpc(src: tuple[Any, ...], k: int, iv: int, iu: int, row: int, col: int) -> np.uint32:
    return lanes_to_packed(fetch_vqpc_lanes(src, k, iv, iu, row, col))



def build_cells(stage: VQStage, prediction: ViewPrediction, slabs: list[LightSlab],
                warp: tuple[Any, ...], budget_bytes: int) -> tuple[Any, ...] | None:
    """``(cell, cb, cm, ph)`` read by :func:`fetch_vqpc` for the one residual ``stage``
    (unsheared power-of-two tiles) on the warped prediction ``warp = (ph, ptr, pw)``, or
    None where the phase images and the cells together outgrow ``budget_bytes`` (or a
    codeword base 32 bits).

    ``cell`` as the module docstring says; ``cb``: codewords as signed lanes
    (:func:`fetch_vqpc_lanes`) clipped to +-255, then one private codeword per cell that
    needs a clamp (:func:`_cell_fixups`; few: where content saturates), all counted
    against the budget; ``cm`` as :func:`fetch_vqpc_lanes` documents."""
    ph, ptr, pw = warp
    st = stage
    V, U, T, S = st.tile
    lv, lu, lt, ls = (int(t).bit_length() - 1 for t in st.tile)
    bst = prediction.block_st
    ct, cs = min(bst, T), min(bst, S)
    grids = [(s.shape[0], s.shape[1], -(-s.shape[2] // ct), -(-s.shape[3] // cs))
             for s in slabs]
    n_cells = sum(int(np.prod(g)) for g in grids)
    budget = budget_bytes
    n_tile = V * U * T * S
    if (ph.nbytes + 8 * (n_cells + st.n_codewords * n_tile) > budget
            or st.n_codewords * n_tile >= 1 << 32 or ph.size >= 1 << 32):
        return None
    c = np.clip(st.codebook.astype(np.int64), -255, 255)
    cb = (c[..., 0] + (c[..., 1] << 16) + (c[..., 2] << 32)).reshape(-1).view(np.uint64)
    lb = bst.bit_length() - 1
    cm = np.zeros((len(slabs), 11), dtype=np.int64)
    parts, off = [], 0
    for k, (slab, (nv, nu, NTc, NSc)) in enumerate(zip(slabs, grids, strict=True)):
        _, _, NTb, NSb = prediction.grid_shape(slab)
        p = ptr[pw[k, 0]:pw[k, 0] + nv * nu * NTb * NSb].reshape(nv, nu, NTb, NSb)
        rc, sc = np.arange(NTc) * ct, np.arange(NSc) * cs
        p = p[:, :, (rc >> lb)[:, None], (sc >> lb)[None, :]].astype(np.uint64)
        iv, iu = np.arange(nv), np.arange(nu)
        code = st.indices[k].astype(np.int64)[
            (iv >> lv)[:, None, None, None], (iu >> lu)[None, :, None, None],
            (rc >> lt)[None, None, :, None], (sc >> ls)[None, None, None, :]]
        uvo = (((iv & (V - 1))[:, None] << lu) | (iu & (U - 1))[None, :]) << (lt + ls)
        base = code * n_tile + uvo[:, :, None, None]
        parts.append((p | (base.astype(np.uint64) << np.uint64(32))).reshape(-1))
        cm[k] = (off, nu, NTc, NSc, ct.bit_length() - 1, cs.bit_length() - 1, pw[k, 4],
                 T - 1, ls, S - 1, NTc * NSc)
        off += parts[-1].size
    cell = np.concatenate(parts)
    dims = np.array([s.shape for s in slabs], np.int64)
    none = np.zeros(0, np.int64)
    flag = _cell_fixups(cell, cb, cm, ph, dims, none, none.view(np.uint64), T * S)
    n_fix = int(flag.sum())
    n_cb = cb.size + n_fix * T * S
    if ph.nbytes + 8 * (n_cells + n_cb) > budget or n_cb >= 1 << 32:
        return None
    if n_fix:
        slot = np.full(flag.size, -1, np.int64)
        slot[np.flatnonzero(flag)] = np.arange(n_fix)
        fix = np.zeros(n_fix * T * S, np.uint64)
        _cell_fixups(cell, cb, cm, ph, dims, slot, fix, T * S)
        cb = np.concatenate([cb, fix])
    return cell, cb, cm, ph
