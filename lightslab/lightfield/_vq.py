"""Vector-quantised light fields: the paper's stage-2 dequantisation (section 4.3) as a
:class:`~lightslab.lightfield._source.SampleSource`.

Data model
----------
A :class:`VQSource` holds one or more *stages*. Each stage partitions every slab into
tiles of ``tile = (V, U, T, S)`` samples (along ``iv``, ``iu``, st ``row``, st ``col``)
and keeps one codebook index per tile. Stage ``j``'s codebook holds, for every codeword
and every sample position inside the tile, the decoded RGB value in *sample space*
(``(K, V*U*T*S, 3)`` integers; any colour transform or chroma subsampling used in training
is already undone, so a fetch never converts colour). A sample's value is the sum over
stages of the addressed codeword samples, clamped to 0..255 (one stage: the paper's VQ;
several: residual multi-stage VQ).

Tile addressing, per slab and stage (the paper's "two subscripting calculations")
-----------------------------------------------------------------------------------
Sample ``(iv, iu, row, col)`` sits at ``(iv, iu, row + shift_row[iv], col + shift_col[iu])``
in the stage's *tiled grid*: the st image of uv sample ``(iv, iu)`` is shifted by an
integer number of st pixels (``shift_* >= 0``; zero everywhere for unsheared tiles, the
paper's case; non-zero shifts shear tiles along a focal plane so a tile follows a scene
point across views). The tiled grid is padded (edge replication) to whole tiles and split
into a ``(NVt, NUt, NTt, NSt)`` grid of tiles stored row-major. Tile coordinates and the
offset inside the tile come from precomputed per-axis tables (no divisions): each table
entry is ``(tile_contribution << 16) | offset_contribution``; the four entries of a sample
add up to ``(tile_index << 16) | offset`` where ``offset`` indexes the tile's samples in
``(V, U, T, S)`` row-major order. Tiles therefore hold at most 65,535 samples.

Numba layout (``numba_src``)
----------------------------
* the paper's unsheared 2x2x2x2 tiles, one or two stages: :func:`fetch_vq_2222` /
  :func:`fetch_vq2_2222` with constant shifts and masks (the renderer's hot path); two
  small stages are fused at load into one product codebook (``K1 * K2`` clamped, packed
  sums; index ``i1 * K2 + i2`` as uint32), read by :func:`fetch_vq_2222`; the paper's 2D
  tiles (1x1x2x2, one stage) likewise by :func:`fetch_vq_1122`;
* one stage, unsheared tiles of power-of-two sizes: ``(idx, cb, meta)`` and
  :func:`fetch_vq_pow2`: shifts and masks give the tile and the offset, then two loads;
* two stages likewise: :func:`fetch_vq2_pow2`;
* one stage otherwise: ``(idx, cb, tab, meta)`` with ``cb`` the packed RGB codebook, uint32
  ``r | g << 8 | b << 16`` flattened ``(K * n)``, so a fetch is table lookups plus two loads
  (index, then codeword sample);
* predictive VQ (a :class:`~._vqpred.ViewPrediction` plus residual stages): where the
  prediction's warped form (prefiltered phase images and block pointers,
  :meth:`~._vqpred.ViewPrediction.warp_parts`) fits :func:`warp_budget`, one
  residual stage on power-of-two tiles is read from *cells* (one word per view and small
  st cell holding both the phase-image pointer and the codeword's base,
  :meth:`VQSource._cell_parts`) by :func:`fetch_vqpc22` (2 x 2 st cells) or
  :func:`fetch_vqpc` (a cell, a phase-image pixel and a codeword, added with no clamp:
  cells that need one read private codewords built at load); where the cells
  do not fit as well, by :func:`fetch_vqpw2222` (2x2x2x2) or :func:`fetch_vqpw` (a
  pointer, a phase-image pixel, an index and a codeword); an
  all-zero single stage (the ``warp`` mode: no residual) is skipped by :func:`fetch_pw`
  (a pointer and a pixel). Otherwise the four-tap prediction: the residual stages' data as
  for several stages, then the prediction's arrays; :func:`fetch_vqp1_pow2` (one stage,
  power-of-two tiles) or :func:`fetch_vqp` (tables). Both forms give the same values;
* several stages: ``cb`` is int64 with 16-bit lanes ``(r + 1024) | (g + 1024) << 16 |
  (b + 1024) << 32`` per stage; lanes are added over stages, then unbiased and clamped.

``meta[j * n_slabs + k] = (idx_offset, tab_v, tab_u, tab_t, tab_s, shift_v, shift_u,
cb_offset, n)`` (int64; offsets into ``idx``, ``tab`` and ``cb``; ``n`` samples per tile).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property
from typing import Any

import numba as nb
import numpy as np
from numpy.typing import NDArray

from ._lightfield import LightField
from ._quad import GeometryError
from ._slab import LightSlab
from ._source import fetch_tagged, tagged_src, unpack_rgb
from ._vqpred import _ONES as _LANES  # 1 in each of the three 16-bit lanes
from ._vqpred import ViewPrediction, pred_lanes, warp_lanes

_NUMBA_DEPS = ("lightslab.lightfield._vqpred",)

Tile = tuple[int, int, int, int]
LANE_BIAS = 1024
MAX_TILE_SAMPLES = 65535
MAX_STAGES = 8  # keeps summed lanes below 0x8000 + bias (see _unbias_lanes)
# Two-stage 2x2x2x2 sources whose K1 * K2 * 16 codeword samples fit this (4 bytes each:
# 16 MiB) are read through one product codebook (see VQSource._product_2222).
PRODUCT_CODEBOOK_MAX = 1 << 22
# The warped prediction (prefiltered phase images) is built while it takes no more memory
# than the raw samples would in the renderer's form (8 bytes each), or than a small floor
# (light fields this small never run short of memory).
WARP_BYTES_PER_SAMPLE = 8
WARP_MIN_BUDGET = 256 << 20


def warp_budget(n_samples: int) -> int:
    """Bytes the warped prediction of a light field of ``n_samples`` may take."""
    return max(WARP_BYTES_PER_SAMPLE * n_samples, WARP_MIN_BUDGET)


@dataclass(frozen=True)
class VQStage:
    """One quantisation stage.

    ``codebook``: ``(K, V*U*T*S, 3)`` int16 decoded values per codeword and tile sample
    (``(V, U, T, S)`` row-major); the first stage's values lie in 0..255, later stages'
    (residuals) in -255..255. ``indices[k]``: slab ``k``'s ``(NVt, NUt, NTt, NSt)`` codeword
    indices. ``shift_row[k]`` (NV,) / ``shift_col[k]`` (NU,): non-negative st shifts of
    each view in the tiled grid (see the module docstring).
    """

    tile: Tile
    codebook: NDArray[np.int16]
    indices: list[NDArray[np.integer]]
    shift_row: list[NDArray[np.int64]] = field(default_factory=list)
    shift_col: list[NDArray[np.int64]] = field(default_factory=list)

    @property
    def n_codewords(self) -> int:
        return int(self.codebook.shape[0])

    @property
    def tile_samples(self) -> int:
        V, U, T, S = self.tile
        return V * U * T * S


def tiled_grid_shape(
    slab_shape: tuple[int, int, int, int],
    tile: Tile,
    shift_row: NDArray[np.int64],
    shift_col: NDArray[np.int64],
) -> tuple[int, int, int, int]:
    """``(NVt, NUt, NTt, NSt)``: tiles per axis of the padded, sheared grid of one slab."""
    nv, nu, nt, ns = slab_shape
    V, U, T, S = tile
    rows = nt + int(shift_row.max(initial=0))
    cols = ns + int(shift_col.max(initial=0))
    return (-(-nv // V), -(-nu // U), -(-rows // T), -(-cols // S))


def _axis_table(n: int, size: int, stride_tiles: int, stride_off: int) -> NDArray[np.int64]:
    i = np.arange(n, dtype=np.int64)
    return ((i // size) * stride_tiles << 16) | ((i % size) * stride_off)


@nb.njit(inline="always", cache=True)
def _unbias_lanes(acc: np.int64, n_stages: int) -> np.uint64:
    """Summed biased 16-bit lanes of ``n_stages`` stages -> clamped lanes ``r | g << 16 |
    b << 32`` (the renderer's form): ``min(max(lane - n_stages * LANE_BIAS, 0), 255)``.

    Branch-free SWAR on all three lanes at once, carry-free while every lane stays below
    ``0x8000 + bias`` (``n_stages <= MAX_STAGES``): fewer instructions per fetch lets more
    random loads overlap, which is what random access and rendering wait on.
    """
    a = np.uint64(acc)
    t = a + np.uint64(0x8000 - n_stages * LANE_BIAS) * _LANES  # bit 15 set: lane >= bias
    keep = ((t >> np.uint64(15)) & _LANES) * np.uint64(0xFFFF)
    v = t & keep & (np.uint64(0x7FFF) * _LANES)  # lane - bias, or 0 where negative
    over = (((v + np.uint64(0x7F00) * _LANES) >> np.uint64(15)) & _LANES) * np.uint64(0xFFFF)
    return (v | over) & (np.uint64(0xFF) * _LANES)


@nb.njit(inline="always", cache=True)
def _lanes_to_packed(lanes: np.uint64) -> np.uint32:
    return np.uint32(
        (lanes & np.uint64(0xFF))
        | ((lanes >> np.uint64(8)) & np.uint64(0xFF00))
        | ((lanes >> np.uint64(16)) & np.uint64(0xFF0000))
    )


@nb.njit(inline="always", cache=True)
def _unbias_pack(acc: np.int64, n_stages: int) -> np.uint32:
    """As :func:`_unbias_lanes`, packed ``r | g << 8 | b << 16``."""
    return _lanes_to_packed(_unbias_lanes(acc, n_stages))


@nb.njit(inline="always", cache=True)
def fetch_vq_pow2(src: tuple[Any, ...], k: int, iv: int, iu: int, row: int, col: int) -> np.uint32:
    """One-stage VQ, unsheared power-of-two tiles: shifts and masks, then two loads.

    ``meta[k] = (idx_offset, NUt, NTt, NSt, log2 V, log2 U, log2 T, log2 S)``.
    """
    idx, cb, meta = src
    lv = meta[k, 4]
    lu = meta[k, 5]
    lt = meta[k, 6]
    ls = meta[k, 7]
    tile = (((iv >> lv) * meta[k, 1] + (iu >> lu)) * meta[k, 2] + (row >> lt)) * meta[k, 3] + (col >> ls)
    off = (
        ((((iv & ((1 << lv) - 1)) << lu) | (iu & ((1 << lu) - 1))) << lt | (row & ((1 << lt) - 1))) << ls
    ) | (col & ((1 << ls) - 1))
    code = np.int64(idx[meta[k, 0] + tile])
    return cb[(code << (lv + lu + lt + ls)) + off]


@nb.njit(inline="always", cache=True)
def fetch_vq_2222(src: tuple[Any, ...], k: int, iv: int, iu: int, row: int, col: int) -> np.uint32:
    """One-stage VQ on the paper's unsheared 2x2x2x2 tiles: constant shifts, two loads.

    ``meta[k] = (idx_offset, tile stride of iv, of iu, of row)`` (column stride 1).
    """
    idx, cb, meta = src
    tile = meta[k, 0] + (iv >> 1) * meta[k, 1] + (iu >> 1) * meta[k, 2] + (row >> 1) * meta[k, 3] + (col >> 1)
    off = ((iv & 1) << 3) | ((iu & 1) << 2) | ((row & 1) << 1) | (col & 1)
    # unsigned subscripts: no negative-index wraparound test on the hot path
    return cb[np.uint64((np.int64(idx[np.uint64(tile)]) << 4) | off)]


@nb.njit(inline="always", cache=True)
def fetch_vq_1122(src: tuple[Any, ...], k: int, iv: int, iu: int, row: int, col: int) -> np.uint32:
    """One-stage VQ on the paper's unsheared 2D tiles (2 x 2 st pixels): constant shifts,
    two loads. ``meta[k]`` as :func:`fetch_vq_2222`'s, strides of iv, iu and row >> 1."""
    idx, cb, meta = src
    tile = meta[k, 0] + iv * meta[k, 1] + iu * meta[k, 2] + (row >> 1) * meta[k, 3] + (col >> 1)
    off = ((row & 1) << 1) | (col & 1)
    return cb[np.uint64((np.int64(idx[np.uint64(tile)]) << 2) | off)]


@nb.njit(inline="always", cache=True)
def fetch_vq2_2222(src: tuple[Any, ...], k: int, iv: int, iu: int, row: int, col: int) -> np.uint32:
    """Two-stage residual VQ on unsheared 2x2x2x2 tiles (same grid for both stages):
    ``meta[k] = (idx_offset stage 1, strides.., idx_offset stage 2, cb offset stage 2)``."""
    idx, cb, meta = src
    t = (iv >> 1) * meta[k, 1] + (iu >> 1) * meta[k, 2] + (row >> 1) * meta[k, 3] + (col >> 1)
    off = ((iv & 1) << 3) | ((iu & 1) << 2) | ((row & 1) << 1) | (col & 1)
    acc = (
        cb[(np.int64(idx[meta[k, 0] + t]) << 4) | off]
        + cb[meta[k, 5] + ((np.int64(idx[meta[k, 4] + t]) << 4) | off)]
    )
    return _unbias_pack(acc, 2)


@nb.njit(inline="always", cache=True)
def _lanes_pow2(idx: Any, cb: Any, m: Any, r: int, iv: int, iu: int, row: int, col: int) -> np.int64:
    # scalar reads only: a row view (m[r]) would cost atomic refcounts in parallel kernels
    lv = m[r, 4]
    lu = m[r, 5]
    lt = m[r, 6]
    ls = m[r, 7]
    tile = (((iv >> lv) * m[r, 1] + (iu >> lu)) * m[r, 2] + (row >> lt)) * m[r, 3] + (col >> ls)
    off = (
        ((((iv & ((1 << lv) - 1)) << lu) | (iu & ((1 << lu) - 1))) << lt | (row & ((1 << lt) - 1))) << ls
    ) | (col & ((1 << ls) - 1))
    code = np.int64(idx[m[r, 0] + tile])
    return cb[m[r, 8] + (code << (lv + lu + lt + ls)) + off]


@nb.njit(inline="always", cache=True)
def fetch_vq2_pow2(src: tuple[Any, ...], k: int, iv: int, iu: int, row: int, col: int) -> np.uint32:
    """Two-stage residual VQ, unsheared power-of-two tiles: two (index, codeword) pairs,
    lanes added, unbiased and clamped. ``meta`` rows as :func:`fetch_vq_pow2` plus the
    stage's codebook offset; stage 2's rows follow stage 1's."""
    idx, cb, meta = src
    n = meta.shape[0] // 2
    acc = _lanes_pow2(idx, cb, meta, k, iv, iu, row, col) + _lanes_pow2(
        idx, cb, meta, n + k, iv, iu, row, col
    )
    return _unbias_pack(acc, 2)


@nb.njit(inline="always", cache=True)
def fetch_vq(src: tuple[Any, ...], k: int, iv: int, iu: int, row: int, col: int) -> np.uint32:
    """One-stage VQ sample: table subscripting -> tile index -> codeword sample."""
    idx, cb, tab, meta = src
    a = (
        tab[meta[k, 1] + iv]
        + tab[meta[k, 2] + iu]
        + tab[meta[k, 3] + row + tab[meta[k, 5] + iv]]
        + tab[meta[k, 4] + col + tab[meta[k, 6] + iu]]
    )
    code = np.int64(idx[meta[k, 0] + (a >> 16)])
    return cb[meta[k, 7] + code * meta[k, 8] + (a & 0xFFFF)]


@nb.njit(inline="always", cache=True)
def _multi_lanes(idx: Any, cb: Any, tab: Any, meta: Any, n: int, k: int, iv: int, iu: int,
                 row: int, col: int) -> np.int64:
    """Summed biased lanes of every stage (table subscripting, any tile and shear)."""
    acc = np.int64(0)
    for j in range(meta.shape[0] // n):
        r = j * n + k
        a = (
            tab[meta[r, 1] + iv]
            + tab[meta[r, 2] + iu]
            + tab[meta[r, 3] + row + tab[meta[r, 5] + iv]]
            + tab[meta[r, 4] + col + tab[meta[r, 6] + iu]]
        )
        code = np.int64(idx[meta[r, 0] + (a >> 16)])
        acc += cb[meta[r, 7] + code * meta[r, 8] + (a & 0xFFFF)]
    return acc


@nb.njit(inline="always", cache=True)
def fetch_vq_multi(src: tuple[Any, ...], k: int, iv: int, iu: int, row: int, col: int) -> np.uint32:
    """Residual multi-stage VQ sample: sum of each stage's codeword sample, clamped."""
    idx, cb, tab, meta, n_slabs = src
    acc = _multi_lanes(idx, cb, tab, meta, n_slabs[0], k, iv, iu, row, col)
    return _unbias_pack(acc, meta.shape[0] // n_slabs[0])


@nb.njit(inline="always", cache=True)
def fetch_vqp(src: tuple[Any, ...], k: int, iv: int, iu: int, row: int, col: int) -> np.uint32:
    """Predictive VQ sample: the view prediction plus every residual stage, clamped
    (``src`` as :func:`fetch_vq_multi`'s, then :meth:`ViewPrediction.numba_parts`)."""
    idx, cb, tab, meta, n_slabs, lanes, ent, ptab, pm = src
    acc = _multi_lanes(idx, cb, tab, meta, n_slabs[0], k, iv, iu, row, col)
    acc += np.int64(pred_lanes(lanes, ent, ptab, pm, k, iv, iu, row, col))
    return _unbias_pack(acc, meta.shape[0] // n_slabs[0])


@nb.njit(inline="always", cache=True)
def _vqp1_acc(src: tuple[Any, ...], k: int, iv: int, iu: int, row: int, col: int) -> np.int64:
    idx, cb, meta, lanes, ent, ptab, pm = src
    acc = np.int64(pred_lanes(lanes, ent, ptab, pm, k, iv, iu, row, col))
    return acc + _lanes_pow2(idx, cb, meta, k, iv, iu, row, col)


@nb.njit(inline="always", cache=True)
def fetch_vqp1_pow2(src: tuple[Any, ...], k: int, iv: int, iu: int, row: int, col: int) -> np.uint32:
    """Predictive VQ, one residual stage on unsheared power-of-two tiles (no stage loop)."""
    return _unbias_pack(_vqp1_acc(src, k, iv, iu, row, col), 1)


@nb.njit(inline="always", cache=True)
def fetch_vqp1_pow2_lanes(src: tuple[Any, ...], k: int, iv: int, iu: int, row: int,
                          col: int) -> np.uint64:
    """:func:`fetch_vqp1_pow2` returning lanes (what the renderer reads)."""
    return _unbias_lanes(_vqp1_acc(src, k, iv, iu, row, col), 1)


@nb.njit(inline="always", cache=True)
def fetch_vqpw_lanes(src: tuple[Any, ...], k: int, iv: int, iu: int, row: int,
                     col: int) -> np.uint64:
    """Predictive VQ from the warped prediction (:meth:`ViewPrediction.warp_parts`), one
    residual stage on unsheared power-of-two tiles: four loads, no interpolation.
    ``src = (idx, cb, meta, ph, ptr, pw)``, ``meta`` as :func:`fetch_vq2_pow2`'s."""
    idx, cb, meta, ph, ptr, pw = src
    acc = np.int64(warp_lanes(ph, ptr, pw, k, iv, iu, row, col))
    return _unbias_lanes(acc + _lanes_pow2(idx, cb, meta, k, iv, iu, row, col), 1)


@nb.njit(inline="always", cache=True)
def fetch_vqpw(src: tuple[Any, ...], k: int, iv: int, iu: int, row: int, col: int) -> np.uint32:
    return _lanes_to_packed(fetch_vqpw_lanes(src, k, iv, iu, row, col))


@nb.njit(inline="always", cache=True)
def fetch_vqpw2222_lanes(src: tuple[Any, ...], k: int, iv: int, iu: int, row: int,
                         col: int) -> np.uint64:
    """:func:`fetch_vqpw_lanes` for 2x2x2x2 residual tiles: constant shifts."""
    idx, cb, meta, ph, ptr, pw = src
    acc = np.int64(warp_lanes(ph, ptr, pw, k, iv, iu, row, col))
    kk = np.uint64(k)
    t = meta[kk, 0] + (((iv >> 1) * meta[kk, 1] + (iu >> 1)) * meta[kk, 2] + (row >> 1)) * meta[
        kk, 3] + (col >> 1)
    off = ((iv & 1) << 3) | ((iu & 1) << 2) | ((row & 1) << 1) | (col & 1)
    return _unbias_lanes(acc + cb[np.uint64((np.int64(idx[np.uint64(t)]) << 4) | off)], 1)


@nb.njit(inline="always", cache=True)
def fetch_vqpw2222(src: tuple[Any, ...], k: int, iv: int, iu: int, row: int,
                   col: int) -> np.uint32:
    return _lanes_to_packed(fetch_vqpw2222_lanes(src, k, iv, iu, row, col))


_M32 = np.uint64(0xFFFFFFFF)
_CELL_BIAS = np.uint64(256) * _LANES  # 256 in each lane: pred + cw + 256 lies in 1..766


@nb.njit(inline="always", cache=True)
def _clamp_cell(s: np.uint64) -> np.uint64:
    """Lanes ``pred + cw + 256`` (each in 1..766) -> ``clamp(pred + cw, 0, 255)``: bit 8
    of a lane says ``>= 0``, bit 9 says ``> 255``. Used at load, to find and fix the cells
    that need a clamp (:func:`_cell_fixups`)."""
    b8 = (s >> np.uint64(8)) & _LANES
    b9 = (s >> np.uint64(9)) & _LANES
    return (s & (b8 * np.uint64(0xFF))) | (b9 * np.uint64(0xFF))


@nb.njit(inline="always", cache=True)
def _cell_offset(cm: Any, kk: Any, row: int, col: int) -> np.uint64:
    """What sample ``(row, col)`` adds to its cell word: the codeword's offset inside the
    tile's view (high half) and ``row * W + col`` into the phase image (low half). The low
    half never carries: a phase pointer plus its offset indexes ``ph``, below 2**32. It
    depends on (row, col) alone, so the renderer's four views share it."""
    return np.uint64(((((row & cm[kk, 7]) << cm[kk, 8]) | (col & cm[kk, 9])) << 32)
                     | (row * cm[kk, 6] + col))


@nb.njit(inline="always", cache=True)
def _cell_index(cm: Any, kk: Any, iv: int, iu: int, row: int, col: int) -> np.uint64:
    # view part and st part apart: the renderer's four views share the st part
    return np.uint64(cm[kk, 0] + (iv * cm[kk, 1] + iu) * cm[kk, 10]
                     + ((row >> cm[kk, 4]) * cm[kk, 3] + (col >> cm[kk, 5])))


@nb.njit(inline="always", cache=True)
def fetch_vqpc_lanes(src: tuple[Any, ...], k: int, iv: int, iu: int, row: int,
                     col: int) -> np.uint64:
    """Predictive VQ, one residual stage on unsheared power-of-two tiles, from *cells*
    (:meth:`VQSource._cell_parts`): one uint64 per view and st cell holds both the
    phase-image pointer (low 32 bits) and the residual codeword's base (high 32 bits), so
    a fetch is three loads (cell, phase pixel, codeword) and two adds, with no clamp:
    codewords are signed lanes ``r + g * 2**16 + b * 2**32`` (int64 arithmetic), whose sum
    with a prediction is the sample's lanes exactly wherever ``pred + cw`` stays in 0..255;
    the few cells where it leaves that range point at private codewords instead, built at
    load (:func:`_cell_fixups`). ``src = (cell, cb, cm, ph)``, ``cm[k] = (cell_off, NU,
    NTc, NSc, log2 ct, log2 cs, W, T - 1, log2 S, S - 1, NTc * NSc)``."""
    cell, cb, cm, ph = src
    kk = np.uint64(k)
    a = cell[_cell_index(cm, kk, iv, iu, row, col)] + _cell_offset(cm, kk, row, col)
    return ph[a & _M32] + cb[a >> np.uint64(32)]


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
    return ph[a & _M32] + cb[a >> np.uint64(32)]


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
                        ci = _cell_index(cm, kk, iv, iu, rc * ct, sc * cs)
                        if slot.shape[0] and slot[ci] < 0:
                            continue
                        w = cell[ci]
                        bad = np.uint64(0)
                        for r in range(rc * ct, min(nt, rc * ct + ct)):
                            for c in range(sc * cs, min(ns, sc * cs + cs)):
                                a = w + _cell_offset(cm, kk, r, c)
                                pred = ph[a & _M32]
                                s = pred + cb[a >> np.uint64(32)] + _CELL_BIAS
                                bad |= (~s >> np.uint64(8)) | (s >> np.uint64(9))
                                if slot.shape[0]:
                                    j = slot[ci] * n_view + np.int64(a >> np.uint64(32)) - np.int64(
                                        w >> np.uint64(32))
                                    fix[j] = _clamp_cell(s) - pred
                        if slot.shape[0]:
                            cell[ci] = (w & _M32) | (np.uint64(base + slot[ci] * n_view)
                                                     << np.uint64(32))
                        else:
                            flag[ci] = (bad & _LANES) != 0
    return flag


@nb.njit(inline="always", cache=True)
def fetch_vqpc22(src: tuple[Any, ...], k: int, iv: int, iu: int, row: int,
                 col: int) -> np.uint32:
    return _lanes_to_packed(fetch_vqpc22_lanes(src, k, iv, iu, row, col))


@nb.njit(inline="always", cache=True)
def fetch_vqpc(src: tuple[Any, ...], k: int, iv: int, iu: int, row: int, col: int) -> np.uint32:
    return _lanes_to_packed(fetch_vqpc_lanes(src, k, iv, iu, row, col))


@nb.njit(inline="always", cache=True)
def fetch_pw_lanes(src: tuple[Any, ...], k: int, iv: int, iu: int, row: int,
                   col: int) -> np.uint64:
    """Prediction only (the one residual stage is all zeros, so it adds nothing and is not
    read): two loads, ``src = (ph, ptr, pw)``."""
    ph, ptr, pw = src
    return warp_lanes(ph, ptr, pw, k, iv, iu, row, col)


@nb.njit(inline="always", cache=True)
def fetch_pw(src: tuple[Any, ...], k: int, iv: int, iu: int, row: int, col: int) -> np.uint32:
    return _lanes_to_packed(fetch_pw_lanes(src, k, iv, iu, row, col))


# packed fetch -> the same fetch returning lanes, for the kinds whose data is the same
_LANES_TWIN: dict[Any, Any] = {
    fetch_vqp1_pow2: fetch_vqp1_pow2_lanes, fetch_vqpw: fetch_vqpw_lanes,
    fetch_vqpw2222: fetch_vqpw2222_lanes, fetch_pw: fetch_pw_lanes, fetch_vqpc: fetch_vqpc_lanes,
    fetch_vqpc22: fetch_vqpc22_lanes,
}


# Both loops read through ``fetch_tagged`` (the source kind is in ``src``'s type), so they
# stay in numba's disk cache instead of recompiling in every process.
@nb.njit(parallel=True, cache=True)
def _decode_slab(src: Any, k: int, nv: int, nu: int, nt: int, ns: int) -> Any:
    out = np.empty((nv, nu, nt, ns), dtype=np.uint32)
    for i in nb.prange(nv * nu):
        iv = i // nu
        iu = i % nu
        for r in range(nt):
            for c in range(ns):
                out[iv, iu, r, c] = _lanes_to_packed(fetch_tagged(src, k, iv, iu, r, c))
    return out


_CHUNK = 2048


@nb.njit(parallel=True, cache=True)
def _first_outside(kvurc: Any, dims: Any) -> int:
    """A row of ``kvurc`` with a sample outside its slab, or -1: a separate pass of
    branch-free sign tests (kept out of the fetch loops, whose short bodies keep more random
    loads in flight); per-slab shapes are read only when the slabs' shapes differ."""
    n = kvurc.shape[0]
    nsl = dims.shape[0]
    uniform = True
    for k in range(1, nsl):
        for j in range(4):
            uniform &= dims[k, j] == dims[0, j]
    nch = (n + _CHUNK - 1) // _CHUNK
    flags = np.zeros(nch, np.int64)
    for ch in nb.prange(nch):
        f = np.int64(0)
        for i in range(ch * _CHUNK, min(n, ch * _CHUNK + _CHUNK)):
            k = kvurc[i, 0]
            kk = 0 if uniform else min(max(k, 0), nsl - 1)
            f |= (k | (nsl - 1 - k) | kvurc[i, 1] | (dims[kk, 0] - 1 - kvurc[i, 1])
                  | kvurc[i, 2] | (dims[kk, 1] - 1 - kvurc[i, 2]) | kvurc[i, 3]
                  | (dims[kk, 2] - 1 - kvurc[i, 3]) | kvurc[i, 4] | (dims[kk, 3] - 1 - kvurc[i, 4]))
        flags[ch] = f
    for ch in range(nch):
        if flags[ch] < 0:
            for i in range(ch * _CHUNK, min(n, ch * _CHUNK + _CHUNK)):
                k = kvurc[i, 0]
                if k < 0 or k >= nsl:
                    return i
                for j in range(4):
                    if kvurc[i, j + 1] < 0 or kvurc[i, j + 1] >= dims[k, j]:
                        return i
    return -1


@nb.njit(parallel=True, cache=True)
def _fetch_many(src: Any, kvurc: Any) -> Any:
    n = kvurc.shape[0]
    out = np.empty(n, dtype=np.uint32)
    for i in nb.prange(n):
        out[i] = _lanes_to_packed(
            fetch_tagged(src, kvurc[i, 0], kvurc[i, 1], kvurc[i, 2], kvurc[i, 3], kvurc[i, 4])
        )
    return out


@nb.njit(parallel=True, cache=True)
def _fetch_many_two_loads(two_d: Any, logs: Any, idx: Any, cb: Any, m4: Any, kvurc: Any,
                          dims: Any, bad: Any) -> Any:
    """:func:`fetch_vq_2222` (``two_d`` None) / :func:`fetch_vq_1122` over many samples of
    slabs of one shape (``dims[0]``; their index arrays then differ only by an offset), in
    chunks of three tight passes: addresses with the bounds test (sign bits of ``x`` and
    ``n - 1 - x``), index gather, codeword gather. Short loop bodies keep more random loads
    in flight than one fused loop does. ``logs``: log2 of the strides (slab, iv, iu, row)
    when all are powers of two, else None (multiplies). ``two_d`` and ``logs`` are None or
    not by type, so numba prunes the untaken branches at compile time: a flag tested in
    the loop costs about 15 %. A chunk with a sample outside is left unfetched and
    reported in ``bad[0]``."""
    n = kvurc.shape[0]
    out = np.empty(n, dtype=np.uint32)  # a bad chunk raises: its slots are never read
    sh = np.uint64(4) if two_d is None else np.uint64(2)
    low = (np.uint64(1) << sh) - np.uint64(1)
    nsl1 = dims.shape[0] - 1
    nv1, nu1, nt1, ns1 = dims[0, 0] - 1, dims[0, 1] - 1, dims[0, 2] - 1, dims[0, 3] - 1
    o0, s1, s2, s3 = m4[0, 0], m4[0, 1], m4[0, 2], m4[0, 3]
    sk = m4[1, 0] - o0 if m4.shape[0] > 1 else 1
    lk = l1 = l2 = l3 = 0
    if logs is not None:
        lk, l1, l2, l3 = logs[0], logs[1], logs[2], logs[3]
    for ch in nb.prange((n + _CHUNK - 1) // _CHUNK):
        lo = ch * _CHUNK
        m = min(n, lo + _CHUNK) - lo
        addr = np.empty(_CHUNK, np.uint64)
        flag = np.int64(0)
        for j in range(m):
            i = lo + j
            k, iv, iu, r, c = kvurc[i, 0], kvurc[i, 1], kvurc[i, 2], kvurc[i, 3], kvurc[i, 4]
            flag |= (k | (nsl1 - k) | iv | (nv1 - iv) | iu | (nu1 - iu) | r | (nt1 - r) | c
                     | (ns1 - c))
            if two_d is None:
                a_v, a_u = iv >> 1, iu >> 1
                o = ((iv & 1) << 3) | ((iu & 1) << 2) | ((r & 1) << 1) | (c & 1)
            else:
                a_v, a_u = iv, iu
                o = ((r & 1) << 1) | (c & 1)
            if logs is None:
                t = o0 + k * sk + a_v * s1 + a_u * s2 + (r >> 1) * s3 + (c >> 1)
            else:
                t = o0 + (k << lk) + (a_v << l1) + (a_u << l2) + ((r >> 1) << l3) + (c >> 1)
            addr[j] = (np.uint64(t) << sh) | np.uint64(o)
        if flag < 0:
            bad[0] = lo
            continue
        for j in range(m):
            addr[j] = (np.uint64(idx[addr[j] >> sh]) << sh) | (addr[j] & low)
        for j in range(m):
            out[lo + j] = cb[addr[j]]
    return out


@nb.njit(inline="always", cache=True)
def _sample_at(kvurc: Any, i: int, dims: Any, nsl1: int) -> tuple[Any, ...]:
    """Row ``i`` of ``kvurc`` as ``(kk, iv, iu, row, col, outside)``: ``kk`` the slab
    clamped into range (safe to index per-slab metadata with), ``outside`` a word whose
    sign bit is set when the sample lies outside its slab (branch-free sign tests)."""
    k, iv, iu, r, c = kvurc[i, 0], kvurc[i, 1], kvurc[i, 2], kvurc[i, 3], kvurc[i, 4]
    kk = np.uint64(min(max(k, 0), nsl1))
    outside = (k | (nsl1 - k) | iv | (dims[kk, 0] - 1 - iv) | iu | (dims[kk, 1] - 1 - iu)
               | r | (dims[kk, 2] - 1 - r) | c | (dims[kk, 3] - 1 - c))
    return kk, iv, iu, r, c, outside


@nb.njit(parallel=True, cache=True)
def _fetch_many_warp(idx: Any, cb: Any, meta: Any, ph: Any, ptr: Any, pw: Any, kvurc: Any,
                     dims: Any, bad: Any) -> Any:
    """:func:`fetch_pw` (``idx``, ``cb`` and ``meta`` None) or :func:`fetch_vqpw` (the
    residual stage as :func:`fetch_vq2_pow2` reads it) over many samples, in chunks of
    tight passes as :func:`_fetch_many_two_loads`: addresses with the bounds test, the
    pointer gather, the index gather, then the phase-image (and codeword) gather. None is
    pruned by type at compile time; the arrays come as separate arguments because a tuple
    of them measured 40 % slower."""
    n = kvurc.shape[0]
    out = np.empty(n, dtype=np.uint32)
    nsl1 = dims.shape[0] - 1
    for ch in nb.prange((n + _CHUNK - 1) // _CHUNK):
        lo = ch * _CHUNK
        m = min(n, lo + _CHUNK) - lo
        ba = np.empty(_CHUNK, np.int64)
        lin = np.empty(_CHUNK, np.int64)
        ta = np.empty(_CHUNK, np.int64)
        flag = np.int64(0)
        for j in range(m):
            kk, iv, iu, r, c, outside = _sample_at(kvurc, lo + j, dims, nsl1)
            flag |= outside
            lb = pw[kk, 5]
            ba[j] = pw[kk, 0] + ((iv * pw[kk, 1] + iu) * pw[kk, 2] + (r >> lb)) * pw[kk, 3] + (
                c >> lb)
            lin[j] = r * pw[kk, 4] + c
            if meta is not None:
                lv, lu, lt, ls = meta[kk, 4], meta[kk, 5], meta[kk, 6], meta[kk, 7]
                t = (((iv >> lv) * meta[kk, 1] + (iu >> lu)) * meta[kk, 2] + (r >> lt)) * meta[
                    kk, 3] + (c >> ls)
                off = (((((iv & ((1 << lv) - 1)) << lu) | (iu & ((1 << lu) - 1))) << lt
                        | (r & ((1 << lt) - 1))) << ls) | (c & ((1 << ls) - 1))
                ta[j] = ((meta[kk, 0] + t) << 16) | off
        if flag < 0:
            bad[0] = lo
            continue
        for j in range(m):
            ba[j] = np.int64(ptr[np.uint64(ba[j])]) + lin[j]
        if meta is None:
            for j in range(m):
                out[lo + j] = _lanes_to_packed(ph[np.uint64(ba[j])])
        else:
            for j in range(m):
                kk = np.uint64(kvurc[lo + j, 0])
                sh = meta[kk, 4] + meta[kk, 5] + meta[kk, 6] + meta[kk, 7]
                code = np.int64(idx[np.uint64(ta[j] >> 16)])
                ta[j] = meta[kk, 8] + (code << sh) + (ta[j] & 0xFFFF)
            for j in range(m):
                acc = np.int64(ph[np.uint64(ba[j])]) + cb[np.uint64(ta[j])]
                out[lo + j] = _unbias_pack(acc, 1)
    return out


@nb.njit(parallel=True, cache=True)
def _fetch_many_cells(cell: Any, cb: Any, cm: Any, ph: Any, kvurc: Any, dims: Any,
                      bad: Any) -> Any:
    """:func:`fetch_vqpc` over many samples, in chunks of tight passes as
    :func:`_fetch_many_two_loads`: cell addresses with the bounds test, the cell gather,
    then the phase-pixel and codeword gathers."""
    n = kvurc.shape[0]
    out = np.empty(n, dtype=np.uint32)
    nsl1 = dims.shape[0] - 1
    for ch in nb.prange((n + _CHUNK - 1) // _CHUNK):
        lo = ch * _CHUNK
        m = min(n, lo + _CHUNK) - lo
        ca = np.empty(_CHUNK, np.uint64)
        off = np.empty(_CHUNK, np.uint64)
        flag = np.int64(0)
        for j in range(m):
            kk, iv, iu, r, c, outside = _sample_at(kvurc, lo + j, dims, nsl1)
            flag |= outside
            ca[j] = _cell_index(cm, kk, iv, iu, r, c)
            off[j] = _cell_offset(cm, kk, r, c)
        if flag < 0:
            bad[0] = lo
            continue
        for j in range(m):
            off[j] += cell[ca[j]]
        for j in range(m):
            a = off[j]
            out[lo + j] = _lanes_to_packed(ph[a & _M32] + cb[a >> np.uint64(32)])
    return out


def _pow2_logs(m4: NDArray[np.int64]) -> NDArray[np.int64] | None:
    strides = [int(m4[1, 0] - m4[0, 0]) if len(m4) > 1 else 1, *map(int, m4[0, 1:4])]
    if all(v > 0 and v & (v - 1) == 0 for v in strides):
        return np.array([v.bit_length() - 1 for v in strides], np.int64)
    return None


def fetch_many(fetch: Any, src: Any, kvurc: Any, dims: Any, check: bool = True) -> Any:
    """Fetch samples at ``kvurc`` (N, 5) ``(k, iv, iu, row, col)`` -> (N,) packed uint32,
    with a packed-RGB ``fetch`` and its ``src``; ``dims`` (n_slabs, 4) the slab shapes.
    Raises IndexError (naming one offending row) if any sample lies outside its slab;
    ``check=False`` skips that test for coordinates known to be inside (outside ones then
    read arbitrary memory); the paper's layouts always test, at little cost."""
    q = np.asarray(kvurc)
    if q.ndim != 2 or q.shape[1] != 5 or not np.issubdtype(q.dtype, np.integer):
        raise IndexError(f"samples must be an (N, 5) integer array (k, iv, iu, row, col), "
                         f"got {q.dtype} {q.shape}")
    q = np.ascontiguousarray(q, np.int64)
    dims = np.ascontiguousarray(dims, np.int64)
    uniform = bool((dims == dims[:1]).all())
    if uniform and (fetch is fetch_vq_2222 or fetch is fetch_vq_1122):
        # bounds always tested here: it costs little next to the two gathers
        bad = np.full(1, -1, np.int64)
        idx, cb, m4 = src
        two_d = np.zeros(0, np.int64) if fetch is fetch_vq_1122 else None
        out = _fetch_many_two_loads(two_d, _pow2_logs(m4), idx, cb, m4, q, dims, bad)
        i = -1 if bad[0] < 0 else _first_outside(q[bad[0]:bad[0] + _CHUNK], dims) + int(bad[0])
    elif fetch is fetch_vqpc or fetch is fetch_vqpc22:
        bad = np.full(1, -1, np.int64)
        cell, cb, cm, ph = src
        out = _fetch_many_cells(cell, cb, cm, ph, q, dims, bad)
        i = -1 if bad[0] < 0 else _first_outside(q[bad[0]:bad[0] + _CHUNK], dims) + int(bad[0])
    elif fetch is fetch_pw or fetch is fetch_vqpw or fetch is fetch_vqpw2222:
        bad = np.full(1, -1, np.int64)
        ph, ptr, pw = src[-3:]
        if fetch is fetch_pw:
            out = _fetch_many_warp(None, None, None, ph, ptr, pw, q, dims, bad)
        else:
            idx, cb, m3 = src[:3]
            out = _fetch_many_warp(idx, cb, m3, ph, ptr, pw, q, dims, bad)
        i = -1 if bad[0] < 0 else _first_outside(q[bad[0]:bad[0] + _CHUNK], dims) + int(bad[0])
    else:
        i = _first_outside(q, dims) if len(q) and check else -1  # uneven slabs: a pass
        out = None if i >= 0 else _fetch_many(tagged_src(_Packed(fetch, tuple(src))), q)
    if i >= 0:
        raise IndexError(f"sample row {i}, (k, iv, iu, row, col) = {tuple(q[i].tolist())}, lies "
                         f"outside its slab (slab shapes (NV, NU, NT, NS): {dims.tolist()})")
    return out


@dataclass(frozen=True)
class _Packed:
    """A fetch returning packed RGB with its data, in the shape ``tagged_src`` reads."""

    numba_fetch: Any
    numba_src: tuple[Any, ...]
    numba_fetch_lanes: bool = False


@dataclass(frozen=True)
class VQSource:
    """A vector-quantised light field read directly by the renderer (O(1) per sample).

    ``slabs``/``background_rgb`` as in :class:`LightField`; ``stages`` as described in the
    module docstring; ``metadata`` is carried along (JSON-serialisable).
    """

    slabs: list[LightSlab]
    stages: list[VQStage]
    background_rgb: tuple[int, int, int] = (0, 0, 0)
    metadata: dict[str, Any] = field(default_factory=dict)
    prediction: ViewPrediction | None = None

    def __post_init__(self) -> None:
        if not 1 <= len(self.stages) <= MAX_STAGES:
            raise GeometryError(f"a VQ light field needs 1..{MAX_STAGES} stages, got "
                                f"{len(self.stages)}")
        if self.prediction is not None:
            self.prediction.validate(self.slabs)
        for j, st in enumerate(self.stages):
            if st.tile_samples > MAX_TILE_SAMPLES or min(st.tile) < 1:
                raise GeometryError(f"stage {j}: tile {st.tile} must hold 1..65535 samples")
            if len(st.indices) != len(self.slabs):
                raise GeometryError(f"stage {j}: {len(st.indices)} index arrays for {len(self.slabs)} slabs")
            if st.codebook.ndim != 3 or st.codebook.shape[1:] != (st.tile_samples, 3):
                raise GeometryError(
                    f"stage {j}: codebook shape {st.codebook.shape} does not match tile "
                    f"{st.tile} ((K, {st.tile_samples}, 3) expected)"
                )
            for k, slab in enumerate(self.slabs):
                sr, sc = self.shifts(j, k)
                want = tiled_grid_shape(slab.shape, st.tile, sr, sc)
                if tuple(st.indices[k].shape) != want:
                    raise GeometryError(
                        f"stage {j}, {slab.name}: index array {st.indices[k].shape}, expected {want}"
                    )
                if sr.shape != (slab.shape[0],) or sc.shape != (slab.shape[1],):
                    raise GeometryError(f"stage {j}, {slab.name}: shift tables mis-sized")
                if (sr.size and sr.min() < 0) or (sc.size and sc.min() < 0):
                    raise GeometryError(f"stage {j}, {slab.name}: shifts must be >= 0")

    def shifts(self, j: int, k: int) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
        st = self.stages[j]
        nv, nu = self.slabs[k].shape[:2]
        sr = st.shift_row[k] if st.shift_row else np.zeros(nv, np.int64)
        sc = st.shift_col[k] if st.shift_col else np.zeros(nu, np.int64)
        return np.asarray(sr, np.int64), np.asarray(sc, np.int64)

    @property
    def n_samples(self) -> int:
        return int(sum(np.prod(s.shape) for s in self.slabs))

    # -- numba form ----------------------------------------------------------------------
    @cached_property
    def _numba(self) -> tuple[Any, tuple[Any, ...]]:
        n_slabs = len(self.slabs)
        kmax = max(st.n_codewords for st in self.stages)
        idx_dtype = np.uint16 if kmax <= 65536 else np.uint32
        idx_parts: list[NDArray[Any]] = []
        tab_parts: list[NDArray[np.int64]] = []
        cb_parts: list[NDArray[Any]] = []
        meta = np.zeros((len(self.stages) * n_slabs, 9), dtype=np.int64)
        idx_off = tab_off = cb_off = 0
        single = len(self.stages) == 1 and self.prediction is None
        for j, st in enumerate(self.stages):
            V, U, T, S = st.tile
            cbv = st.codebook.astype(np.int64)
            if single:
                c = np.clip(cbv, 0, 255)
                packed = (c[..., 0] | (c[..., 1] << 8) | (c[..., 2] << 16)).astype(np.uint32)
            else:
                c = np.clip(cbv, -LANE_BIAS + 1, LANE_BIAS - 1) + LANE_BIAS
                packed = c[..., 0] | (c[..., 1] << 16) | (c[..., 2] << 32)
            cb_parts.append(packed.reshape(-1))
            for k, slab in enumerate(self.slabs):
                nv, nu = slab.shape[:2]
                sr, sc = self.shifts(j, k)
                _, NUt, NTt, NSt = tiled_grid_shape(slab.shape, st.tile, sr, sc)
                tabs = [
                    _axis_table(nv, V, NUt * NTt * NSt, U * T * S),
                    _axis_table(nu, U, NTt * NSt, T * S),
                    _axis_table(NTt * T, T, NSt, S),
                    _axis_table(NSt * S, S, 1, 1),
                    sr,
                    sc,
                ]
                row = [idx_off]
                for t in tabs:
                    row.append(tab_off)
                    tab_parts.append(t)
                    tab_off += t.size
                row += [cb_off, st.tile_samples]
                meta[j * n_slabs + k] = row
                idx_parts.append(np.ascontiguousarray(st.indices[k], dtype=idx_dtype).ravel())
                idx_off += idx_parts[-1].size
            cb_off += cb_parts[-1].size
        idx = np.concatenate(idx_parts)
        tab = np.concatenate(tab_parts).astype(np.int64)
        cb = np.concatenate(cb_parts)
        if self.prediction is not None:
            warp = self._warp_parts() if len(self.stages) == 1 else None  # one stage only
            if warp is not None and not self.stages[0].codebook.any():
                return fetch_pw, warp
            if warp is not None and self._pow2_unsheared and len(self.stages) == 1:
                cells = self._cell_parts(warp)
                if cells is not None:
                    two = bool((cells[2][:, [4, 5, 7, 8, 9]] == 1).all())  # 2 x 2 st
                    return (fetch_vqpc22 if two else fetch_vqpc), cells
                f = fetch_vqpw2222 if self.stages[0].tile == (2, 2, 2, 2) else fetch_vqpw
                return f, (idx, cb.astype(np.int64), self._pow2_meta(meta), *warp)
            pred = self.prediction.numba_parts(self.slabs)
            n_arr = np.array([n_slabs], np.int64)
            if self._pow2_unsheared and len(self.stages) == 1:
                return fetch_vqp1_pow2, (idx, cb.astype(np.int64), self._pow2_meta(meta), *pred)
            return fetch_vqp, (idx, cb.astype(np.int64), tab, meta, n_arr, *pred)
        if (
            self._pow2_unsheared
            and len(self.stages) <= 2
            and all(st.tile == (2, 2, 2, 2) for st in self.stages)
        ):
            m4 = np.zeros((n_slabs, 6), dtype=np.int64)
            m4[:, :4] = self._tile_strides(meta, (2, 2, 2, 2))
            if not single:  # stage 2's index and codebook offsets
                m4[:, 4] = meta[n_slabs:2 * n_slabs, 0]
                m4[:, 5] = meta[n_slabs:2 * n_slabs, 7]
            if single:
                return fetch_vq_2222, (idx, cb.astype(np.uint32), m4)
            K1, K2 = (st.n_codewords for st in self.stages)
            if K1 * K2 * 16 <= PRODUCT_CODEBOOK_MAX:
                return self._product_2222(m4)
            return fetch_vq2_2222, (idx, cb.astype(np.int64), m4)
        if single and self._pow2_unsheared and self.stages[0].tile == (1, 1, 2, 2):
            return fetch_vq_1122, (idx, cb.astype(np.uint32), self._tile_strides(meta, (1, 1, 2, 2)))
        if single and self._pow2_unsheared:
            st = self.stages[0]
            logs = [int(t).bit_length() - 1 for t in st.tile]
            m2 = np.zeros((n_slabs, 8), dtype=np.int64)
            for k, slab in enumerate(self.slabs):
                g = tiled_grid_shape(slab.shape, st.tile, *self.shifts(0, k))
                m2[k] = (meta[k, 0], g[1], g[2], g[3], *logs)
            return fetch_vq_pow2, (idx, cb.astype(np.uint32), m2)
        if len(self.stages) == 2 and self._pow2_unsheared:
            return fetch_vq2_pow2, (idx, cb.astype(np.int64), self._pow2_meta(meta))
        if single:
            return fetch_vq, (idx, cb.astype(np.uint32), tab, meta)
        return fetch_vq_multi, (idx, cb.astype(np.int64), tab, meta, np.array([n_slabs], np.int64))

    def _warp_parts(self) -> tuple[Any, ...] | None:
        """The prediction's warped form, or None where it would outgrow :func:`warp_budget`
        (quarter-pixel files with dense references or large shifts) or 32-bit pointers: the
        four-tap form is read instead, the same values, slower."""
        assert self.prediction is not None
        return self.prediction.warp_parts(self.slabs, warp_budget(self.n_samples))

    def _cell_parts(self, warp: tuple[Any, ...]) -> tuple[Any, ...] | None:
        """``(cell, cb, cm, ph)`` read by :func:`fetch_vqpc`, or None where the phase images
        and the cells together outgrow :func:`warp_budget` (or a codeword base 32 bits).

        A *cell* is ``ct x cs`` st samples of one view, ``ct = min(block_st, T)`` (likewise
        ``cs``), so both the prediction's block and the residual's tile are constant over
        it. ``cell[k][iv, iu, rc, sc] = ptr | base << 32``: ``ptr`` the view's phase-image
        pointer for that block (:meth:`ViewPrediction.warp_parts`), ``base`` the codebook
        offset of the tile's codeword plus the view's offset inside the tile. ``cb``:
        codewords as signed lanes (:func:`fetch_vqpc_lanes`) clipped to +-255, then one
        private codeword per cell that needs a clamp (:func:`_cell_fixups`; few: where
        content saturates), all counted against the budget."""
        assert self.prediction is not None
        ph, ptr, pw = warp
        st = self.stages[0]
        V, U, T, S = st.tile
        lv, lu, lt, ls = (int(t).bit_length() - 1 for t in st.tile)
        bst = self.prediction.block_st
        ct, cs = min(bst, T), min(bst, S)
        grids = [(s.shape[0], s.shape[1], -(-s.shape[2] // ct), -(-s.shape[3] // cs))
                 for s in self.slabs]
        n_cells = sum(int(np.prod(g)) for g in grids)
        budget = warp_budget(self.n_samples)
        n_tile = V * U * T * S
        if (ph.nbytes + 8 * (n_cells + st.n_codewords * n_tile) > budget
                or st.n_codewords * n_tile >= 1 << 32 or ph.size >= 1 << 32):
            return None
        c = np.clip(st.codebook.astype(np.int64), -255, 255)
        cb = (c[..., 0] + (c[..., 1] << 16) + (c[..., 2] << 32)).reshape(-1).view(np.uint64)
        lb = bst.bit_length() - 1
        cm = np.zeros((len(self.slabs), 11), dtype=np.int64)
        parts, off = [], 0
        for k, (slab, (nv, nu, NTc, NSc)) in enumerate(zip(self.slabs, grids, strict=True)):
            _, _, NTb, NSb = self.prediction.grid_shape(slab)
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
        dims = np.array([s.shape for s in self.slabs], np.int64)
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

    def _tile_strides(self, meta: NDArray[np.int64], tile: Tile) -> NDArray[np.int64]:
        """Per slab ``(idx_offset, tile stride of iv, of iu, of row)`` of stage 1 (the
        constant-shift fetches' metadata; column stride 1)."""
        m4 = np.zeros((len(self.slabs), 4), dtype=np.int64)
        for k, slab in enumerate(self.slabs):
            g = tiled_grid_shape(slab.shape, tile, *self.shifts(0, k))
            m4[k] = (meta[k, 0], g[1] * g[2] * g[3], g[2] * g[3], g[3])
        return m4

    def _pow2_meta(self, meta: NDArray[np.int64]) -> NDArray[np.int64]:
        """Per stage and slab ``(idx_offset, NUt, NTt, NSt, log2 V, U, T, S, cb_offset)``."""
        n_slabs = len(self.slabs)
        m3 = np.zeros((len(self.stages) * n_slabs, 9), dtype=np.int64)
        for j, st in enumerate(self.stages):
            logs = [int(t).bit_length() - 1 for t in st.tile]
            for k, slab in enumerate(self.slabs):
                g = tiled_grid_shape(slab.shape, st.tile, *self.shifts(j, k))
                r = j * n_slabs + k
                m3[r] = (meta[r, 0], g[1], g[2], g[3], *logs, meta[r, 7])
        return m3

    def _product_2222(self, m4: NDArray[np.int64]) -> tuple[Any, tuple[Any, ...]]:
        """Two small stages as one: every (codeword 1, codeword 2) sum, clamped and packed,
        so a fetch is the one-stage fetch (one index, one codeword load) on index
        ``i1 * K2 + i2``. Decodes exactly what the two-stage fetch decodes."""
        s1, s2 = self.stages
        K2 = s2.n_codewords
        tot = s1.codebook.astype(np.int32)[:, None] + s2.codebook.astype(np.int32)[None, :]
        c = np.clip(tot, 0, 255).astype(np.uint32).reshape(-1, 16, 3)
        cb = c[..., 0] | (c[..., 1] << 8) | (c[..., 2] << 16)
        parts, m = [], m4[:, :4].copy()
        off = 0
        for k in range(len(self.slabs)):
            comb = s1.indices[k].astype(np.uint32) * np.uint32(K2) + s2.indices[k].astype(np.uint32)
            parts.append(comb.ravel())
            m[k, 0] = off
            off += comb.size
        return fetch_vq_2222, (np.concatenate(parts), cb.reshape(-1).astype(np.uint32), m)

    @property
    def _pow2_unsheared(self) -> bool:
        for j, st in enumerate(self.stages):
            if any(t & (t - 1) for t in st.tile):
                return False
            for k in range(len(self.slabs)):
                sr, sc = self.shifts(j, k)
                if sr.any() or sc.any():
                    return False
        return True

    # -- the SampleSource protocol (what the renderer reads) ---------------------------
    @property
    def packed_fetch(self) -> Any:
        """``fetch`` returning packed uint32 ``r | g << 8 | b << 16`` (with
        :attr:`packed_src`); decoding and random-access tests use this form."""
        return self._numba[0]

    @property
    def packed_src(self) -> tuple[Any, ...]:
        return self._numba[1]

    @property
    def numba_fetch_lanes(self) -> bool:
        """True when :attr:`numba_fetch` returns uint64 lanes ``r | g << 16 | b << 32``
        (the renderer's blending form: the one-stage power-of-two paths, and two stages fused
        into one product codebook, store their codebook so, which saves spreading every
        fetched sample; one-stage predictive power-of-two files compute lanes anyway)."""
        return self._numba[0] in (fetch_vq_2222, fetch_vq_1122, fetch_vq_pow2, *_LANES_TWIN)

    @cached_property
    def _lanes_src(self) -> tuple[Any, ...]:
        if self._numba[0] in _LANES_TWIN:  # computed lanes: the data is the same
            return self._numba[1]
        idx, cb, meta = self._numba[1]
        c = cb.astype(np.uint64)
        lanes = (c & 0xFF) | ((c & 0xFF00) << np.uint64(8)) | ((c & 0xFF0000) << np.uint64(16))
        return (idx, lanes, meta)

    @property
    def numba_fetch(self) -> Any:
        return _LANES_TWIN.get(self._numba[0], self._numba[0])

    @property
    def numba_src(self) -> tuple[Any, ...]:
        return self._lanes_src if self.numba_fetch_lanes else self._numba[1]

    # -- full decode ---------------------------------------------------------------------
    def decode_slab_packed(self, k: int) -> NDArray[np.uint32]:
        """Slab ``k`` fully dequantised, packed RGB ``(NV, NU, NT, NS)`` uint32 (the same
        ``fetch`` code and data as the renderer reads, so both always agree)."""
        nv, nu, nt, ns = self.slabs[k].shape
        return _decode_slab(tagged_src(_Packed(self.packed_fetch, self.packed_src)), k, nv, nu, nt, ns)

    def decode_slab(self, k: int) -> NDArray[np.uint8]:
        """Slab ``k`` fully dequantised, ``(NV, NU, NT, NS, 3)`` uint8 RGB."""
        return unpack_rgb(self.decode_slab_packed(k))

    def to_lightfield(self) -> LightField:
        """Full decompression into an in-memory :class:`LightField`."""
        return LightField(
            list(self.slabs),
            [self.decode_slab(k) for k in range(len(self.slabs))],
            metadata=dict(self.metadata),
            background_rgb=self.background_rgb,
        )

    def fetch_many(self, kvurc: NDArray[np.int64], check: bool = True) -> NDArray[np.uint32]:
        """Random access: packed RGB ``r | g << 8 | b << 16`` of samples ``kvurc`` (N, 5)
        ``(k, iv, iu, row, col)``, on all cores. IndexError for samples outside a slab;
        ``check=False`` trusts the coordinates (faster; outside ones read arbitrary memory)."""
        dims = np.array([s.shape for s in self.slabs], dtype=np.int64)
        return fetch_many(self.packed_fetch, self.packed_src, kvurc, dims, check)
