"""Fetch kernels of the VQ layouts without prediction (the paper's section 4.3).

Each ``fetch_*`` is ``@numba.njit(inline="always")`` with the renderer's signature
``fetch(src, k, iv, iu, row, col)`` (see :mod:`._dispatch`) and returns packed RGB
``r | g << 8 | b << 16`` (uint32); the one-stage power-of-two fetches read a codebook
stored either packed or as lanes and return that form (see :mod:`._layouts`). ``src`` and
``meta`` are described with each fetch; :mod:`._vq` documents the tile addressing.
"""

from __future__ import annotations

from typing import Any

import numba as nb
import numpy as np

from ._lanes import unbias_pack

# modules whose njit helpers these fetches inline (folded into the kernel cache key)
_NUMBA_DEPS = ("lightslab.lightfield.sources._lanes",)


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
    return unbias_pack(acc, 2)


@nb.njit(inline="always", cache=True)
def lanes_pow2(idx: Any, cb: Any, m: Any, r: int, iv: int, iu: int, row: int, col: int) -> np.int64:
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
    acc = lanes_pow2(idx, cb, meta, k, iv, iu, row, col) + lanes_pow2(
        idx, cb, meta, n + k, iv, iu, row, col
    )
    return unbias_pack(acc, 2)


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
def multi_lanes(idx: Any, cb: Any, tab: Any, meta: Any, n: int, k: int, iv: int, iu: int,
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
    acc = multi_lanes(idx, cb, tab, meta, n_slabs[0], k, iv, iu, row, col)
    return unbias_pack(acc, meta.shape[0] // n_slabs[0])

