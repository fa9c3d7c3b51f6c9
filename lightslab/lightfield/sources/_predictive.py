"""Fetch kernels of predictive VQ: a view prediction (:mod:`._prediction`) plus residual
stages, and the prediction alone.

Two forms of the prediction, the same values: the *four-tap* model
(:func:`~._prediction.pred_lanes`: entry lookup and a bilinear quarter-pixel read) and the
*warped* form (:func:`~._prediction.warp_lanes`: prefiltered phase images read at a block
pointer, two loads). The cell form, faster still, is in :mod:`._cells`. Each ``*_lanes``
fetch returns lanes ``r | g << 16 | b << 32`` (what the renderer blends) and its packed twin
``r | g << 8 | b << 16`` reads the same data.
"""

from __future__ import annotations

from typing import Any

import numba as nb
import numpy as np

from ._lanes import lanes_to_packed, unbias_lanes, unbias_pack
from ._prediction import pred_lanes, warp_lanes
from ._vqkernels import lanes_pow2, multi_lanes

# modules whose njit helpers these fetches inline (folded into the kernel cache key)
_NUMBA_DEPS = (
    "lightslab.lightfield.sources._lanes",
    "lightslab.lightfield.sources._prediction",
    "lightslab.lightfield.sources._vqkernels",
)


@nb.njit(inline="always", cache=True)
def fetch_vqp(src: tuple[Any, ...], k: int, iv: int, iu: int, row: int, col: int) -> np.uint32:
    """Predictive VQ sample: the view prediction plus every residual stage, clamped
    (``src`` as :func:`fetch_vq_multi`'s, then :meth:`ViewPrediction.numba_parts`)."""
    idx, cb, tab, meta, n_slabs, lanes, ent, ptab, pm = src
    acc = multi_lanes(idx, cb, tab, meta, n_slabs[0], k, iv, iu, row, col)
    acc += np.int64(pred_lanes(lanes, ent, ptab, pm, k, iv, iu, row, col))
    return unbias_pack(acc, meta.shape[0] // n_slabs[0])


@nb.njit(inline="always", cache=True)
def _vqp1_acc(src: tuple[Any, ...], k: int, iv: int, iu: int, row: int, col: int) -> np.int64:
    idx, cb, meta, lanes, ent, ptab, pm = src
    acc = np.int64(pred_lanes(lanes, ent, ptab, pm, k, iv, iu, row, col))
    return acc + lanes_pow2(idx, cb, meta, k, iv, iu, row, col)


@nb.njit(inline="always", cache=True)
def fetch_vqp1_pow2(src: tuple[Any, ...], k: int, iv: int, iu: int, row: int, col: int) -> np.uint32:
    """Predictive VQ, one residual stage on unsheared power-of-two tiles (no stage loop)."""
    return unbias_pack(_vqp1_acc(src, k, iv, iu, row, col), 1)


@nb.njit(inline="always", cache=True)
def fetch_vqp1_pow2_lanes(src: tuple[Any, ...], k: int, iv: int, iu: int, row: int,
                          col: int) -> np.uint64:
    """:func:`fetch_vqp1_pow2` returning lanes (what the renderer reads)."""
    return unbias_lanes(_vqp1_acc(src, k, iv, iu, row, col), 1)


@nb.njit(inline="always", cache=True)
def fetch_vqpw_lanes(src: tuple[Any, ...], k: int, iv: int, iu: int, row: int,
                     col: int) -> np.uint64:
    """Predictive VQ from the warped prediction (:meth:`ViewPrediction.warp_parts`), one
    residual stage on unsheared power-of-two tiles: four loads, no interpolation.
    ``src = (idx, cb, meta, ph, ptr, pw)``, ``meta`` as :func:`fetch_vq2_pow2`'s."""
    idx, cb, meta, ph, ptr, pw = src
    acc = np.int64(warp_lanes(ph, ptr, pw, k, iv, iu, row, col))
    return unbias_lanes(acc + lanes_pow2(idx, cb, meta, k, iv, iu, row, col), 1)


@nb.njit(inline="always", cache=True)
def fetch_vqpw(src: tuple[Any, ...], k: int, iv: int, iu: int, row: int, col: int) -> np.uint32:
    return lanes_to_packed(fetch_vqpw_lanes(src, k, iv, iu, row, col))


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
    return unbias_lanes(acc + cb[np.uint64((np.int64(idx[np.uint64(t)]) << 4) | off)], 1)


@nb.njit(inline="always", cache=True)
def fetch_vqpw2222(src: tuple[Any, ...], k: int, iv: int, iu: int, row: int,
                   col: int) -> np.uint32:
    return lanes_to_packed(fetch_vqpw2222_lanes(src, k, iv, iu, row, col))


@nb.njit(inline="always", cache=True)
def fetch_pw_lanes(src: tuple[Any, ...], k: int, iv: int, iu: int, row: int,
                   col: int) -> np.uint64:
    """Prediction only (the one residual stage is all zeros, so it adds nothing and is not
    read): two loads, ``src = (ph, ptr, pw)``."""
    ph, ptr, pw = src
    return warp_lanes(ph, ptr, pw, k, iv, iu, row, col)


@nb.njit(inline="always", cache=True)
def fetch_pw(src: tuple[Any, ...], k: int, iv: int, iu: int, row: int, col: int) -> np.uint32:
    return lanes_to_packed(fetch_pw_lanes(src, k, iv, iu, row, col))

