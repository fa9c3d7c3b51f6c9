"""Loops over many samples: full decoding of a slab and batch random access
(:func:`fetch_many`), on all cores.

The generic loops read through :func:`~._dispatch.fetch_tagged` (the source kind is in
``src``'s type), so they stay in numba's disk cache instead of recompiling in every process.
The layouts random access reads most (the paper's tiles, the warped prediction, cells) have
loops of their own, in chunks of tight passes (addresses with the bounds test, then one
gather per pass): short loop bodies keep more random loads in flight than one fused loop,
and each pass prefetches the addresses the next one reads (:func:`~._prefetch.prefetch`),
so a pass's DRAM loads overlap its own work instead of waiting for the next pass (2-2.9x on
Lego's predictive, warp and pow2 files, measured beside the loops without). Where every
slab has one shape the per-slab tables are read once per call instead of once per sample.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Any

import numba as nb
import numpy as np
from numpy.typing import NDArray

from . import _cells, _prefetch
from ._cells import M32, cell_index, cell_offset, fetch_vqpc, fetch_vqpc22
from ._dispatch import fetch_tagged, kernel_stamp, tagged_src
from ._lanes import lanes_to_packed, unbias_pack
from ._predictive import fetch_pw, fetch_vqpw, fetch_vqpw2222
from ._prefetch import prefetch
from ._vqkernels import fetch_vq_1122, fetch_vq_2222, fetch_vq_pow2


@functools.cache
def _stamp() -> np.ndarray:
    """Cache key of the loops below that inline helpers of :mod:`._cells` and
    :mod:`._lanes` (see :func:`~._dispatch.kernel_stamp`)."""
    return kernel_stamp(_cells.__name__, _prefetch.__name__)


@nb.njit(parallel=True, cache=True)
def _decode_slab(src: Any, k: int, nv: int, nu: int, nt: int, ns: int) -> Any:
    out = np.empty((nv, nu, nt, ns), dtype=np.uint32)
    for i in nb.prange(nv * nu):
        iv = i // nu
        iu = i % nu
        for r in range(nt):
            for c in range(ns):
                out[iv, iu, r, c] = lanes_to_packed(fetch_tagged(src, k, iv, iu, r, c))
    return out


CHUNK = 2048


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
    nch = (n + CHUNK - 1) // CHUNK
    flags = np.zeros(nch, np.int64)
    for ch in nb.prange(nch):
        f = np.int64(0)
        for i in range(ch * CHUNK, min(n, ch * CHUNK + CHUNK)):
            k = kvurc[i, 0]
            kk = 0 if uniform else min(max(k, 0), nsl - 1)
            f |= (k | (nsl - 1 - k) | kvurc[i, 1] | (dims[kk, 0] - 1 - kvurc[i, 1])
                  | kvurc[i, 2] | (dims[kk, 1] - 1 - kvurc[i, 2]) | kvurc[i, 3]
                  | (dims[kk, 2] - 1 - kvurc[i, 3]) | kvurc[i, 4] | (dims[kk, 3] - 1 - kvurc[i, 4]))
        flags[ch] = f
    for ch in range(nch):
        if flags[ch] < 0:
            for i in range(ch * CHUNK, min(n, ch * CHUNK + CHUNK)):
                k = kvurc[i, 0]
                if k < 0 or k >= nsl:
                    return i
                for j in range(4):
                    if kvurc[i, j + 1] < 0 or kvurc[i, j + 1] >= dims[k, j]:
                        return i
    return -1


@nb.njit(parallel=True, cache=True)
def _fetch_many(src: Any, kvurc: Any, out: Any) -> Any:
    n = kvurc.shape[0]
    for i in nb.prange(n):
        out[i] = lanes_to_packed(
            fetch_tagged(src, kvurc[i, 0], kvurc[i, 1], kvurc[i, 2], kvurc[i, 3], kvurc[i, 4])
        )
    return out


@nb.njit(parallel=True, cache=True)
def _fetch_many_two_loads(stamp: Any, two_d: Any, logs: Any, idx: Any, cb: Any, m4: Any,
                          kvurc: Any, dims: Any, bad: Any, out: Any) -> Any:
    """:func:`fetch_vq_2222` (``two_d`` None) / :func:`fetch_vq_1122` over many samples of
    slabs of one shape (``dims[0]``; their index arrays then differ only by an offset), in
    chunks of three tight passes: addresses with the bounds test (sign bits of ``x`` and
    ``n - 1 - x``), index gather, codeword gather. Short loop bodies keep more random loads
    in flight than one fused loop does. ``logs``: log2 of the strides (slab, iv, iu, row)
    when all are powers of two, else None (multiplies). ``two_d`` and ``logs`` are None or
    not by type, so numba prunes the untaken branches at compile time: a flag tested in
    the loop costs about 15 %. A chunk with a sample outside is left unfetched and
    reported in ``bad[0]`` (the caller raises: its slots of ``out`` are never read)."""
    n = kvurc.shape[0]
    sh = np.uint64(4) if two_d is None else np.uint64(2)
    low = (np.uint64(1) << sh) - np.uint64(1)
    nsl1 = dims.shape[0] - 1
    nv1, nu1, nt1, ns1 = dims[0, 0] - 1, dims[0, 1] - 1, dims[0, 2] - 1, dims[0, 3] - 1
    o0, s1, s2, s3 = m4[0, 0], m4[0, 1], m4[0, 2], m4[0, 3]
    sk = m4[1, 0] - o0 if m4.shape[0] > 1 else 1
    lk = l1 = l2 = l3 = 0
    if logs is not None:
        lk, l1, l2, l3 = logs[0], logs[1], logs[2], logs[3]
    for ch in nb.prange((n + CHUNK - 1) // CHUNK):
        lo = ch * CHUNK
        m = min(n, lo + CHUNK) - lo
        addr = np.empty(CHUNK, np.uint64)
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
            prefetch(idx, np.uint64(t))
        if flag < 0:
            bad[0] = lo
            continue
        for j in range(m):
            addr[j] = (np.uint64(idx[addr[j] >> sh]) << sh) | (addr[j] & low)
            prefetch(cb, addr[j])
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
def _fetch_many_warp(stamp: Any, idx: Any, cb: Any, meta: Any, ph: Any, ptr: Any, pw: Any,
                     kvurc: Any, dims: Any, bad: Any, out: Any) -> Any:
    """:func:`fetch_pw` (``idx``, ``cb`` and ``meta`` None) or :func:`fetch_vqpw` (the
    residual stage as :func:`fetch_vq2_pow2` reads it) over many samples, in chunks of
    tight passes as :func:`_fetch_many_two_loads`: addresses with the bounds test, the
    pointer gather, the index gather, then the phase-image (and codeword) gather. None is
    pruned by type at compile time; the arrays come as separate arguments because a tuple
    of them measured 40 % slower. ``stamp``: :func:`_stamp` (unused; the cache key)."""
    n = kvurc.shape[0]
    nsl1 = dims.shape[0] - 1
    for ch in nb.prange((n + CHUNK - 1) // CHUNK):
        lo = ch * CHUNK
        m = min(n, lo + CHUNK) - lo
        ba = np.empty(CHUNK, np.int64)
        lin = np.empty(CHUNK, np.int64)
        ta = np.empty(CHUNK, np.int64)
        flag = np.int64(0)
        for j in range(m):
            kk, iv, iu, r, c, outside = _sample_at(kvurc, lo + j, dims, nsl1)
            flag |= outside
            lb = pw[kk, 5]
            ba[j] = pw[kk, 0] + ((iv * pw[kk, 1] + iu) * pw[kk, 2] + (r >> lb)) * pw[kk, 3] + (
                c >> lb)
            lin[j] = r * pw[kk, 4] + c
            prefetch(ptr, np.uint64(ba[j]))
            if meta is not None:
                lv, lu, lt, ls = meta[kk, 4], meta[kk, 5], meta[kk, 6], meta[kk, 7]
                t = (((iv >> lv) * meta[kk, 1] + (iu >> lu)) * meta[kk, 2] + (r >> lt)) * meta[
                    kk, 3] + (c >> ls)
                off = (((((iv & ((1 << lv) - 1)) << lu) | (iu & ((1 << lu) - 1))) << lt
                        | (r & ((1 << lt) - 1))) << ls) | (c & ((1 << ls) - 1))
                ta[j] = ((meta[kk, 0] + t) << 16) | off
                prefetch(idx, np.uint64(meta[kk, 0] + t))
        if flag < 0:
            bad[0] = lo
            continue
        for j in range(m):
            ba[j] = np.int64(ptr[np.uint64(ba[j])]) + lin[j]
            prefetch(ph, np.uint64(ba[j]))
        if meta is None:
            for j in range(m):
                out[lo + j] = lanes_to_packed(ph[np.uint64(ba[j])])
        else:
            for j in range(m):
                kk = np.uint64(kvurc[lo + j, 0])
                sh = meta[kk, 4] + meta[kk, 5] + meta[kk, 6] + meta[kk, 7]
                code = np.int64(idx[np.uint64(ta[j] >> 16)])
                ta[j] = meta[kk, 8] + (code << sh) + (ta[j] & 0xFFFF)
                prefetch(cb, np.uint64(ta[j]))
            for j in range(m):
                acc = np.int64(ph[np.uint64(ba[j])]) + cb[np.uint64(ta[j])]
                out[lo + j] = unbias_pack(acc, 1)
    return out


@nb.njit(parallel=True, cache=True)
def _fetch_many_cells(stamp: Any, cell: Any, cb: Any, cm: Any, ph: Any, kvurc: Any,
                      dims: Any, bad: Any, out: Any) -> Any:
    """:func:`fetch_vqpc` over many samples, in chunks of tight passes as
    :func:`_fetch_many_two_loads`: cell addresses with the bounds test, the cell gather,
    then the phase-pixel and codeword gathers. ``stamp``: :func:`_stamp` (unused; the
    cache key)."""
    n = kvurc.shape[0]
    nsl1 = dims.shape[0] - 1
    for ch in nb.prange((n + CHUNK - 1) // CHUNK):
        lo = ch * CHUNK
        m = min(n, lo + CHUNK) - lo
        ca = np.empty(CHUNK, np.uint64)
        off = np.empty(CHUNK, np.uint64)
        flag = np.int64(0)
        for j in range(m):
            kk, iv, iu, r, c, outside = _sample_at(kvurc, lo + j, dims, nsl1)
            flag |= outside
            ca[j] = cell_index(cm, kk, iv, iu, r, c)
            prefetch(cell, ca[j])
            off[j] = cell_offset(cm, kk, r, c)
        if flag < 0:
            bad[0] = lo
            continue
        for j in range(m):
            off[j] += cell[ca[j]]
            prefetch(ph, off[j] & M32)
        for j in range(m):
            a = off[j]
            out[lo + j] = lanes_to_packed(ph[a & M32] + cb[a >> np.uint64(32)])
    return out


@nb.njit(parallel=True, cache=True)
def _fetch_many_pow2(stamp: Any, idx: Any, cb: Any, meta: Any, kvurc: Any, dims: Any,
                     bad: Any, out: Any) -> Any:
    """:func:`fetch_vq_pow2` (one stage, any unsheared power-of-two tile) over many samples,
    in chunks of tight passes as :func:`_fetch_many_two_loads`: tile addresses with the
    bounds test, the index gather, the codeword gather, each prefetched a pass ahead."""
    n = kvurc.shape[0]
    nsl1 = dims.shape[0] - 1
    for ch in nb.prange((n + CHUNK - 1) // CHUNK):
        lo = ch * CHUNK
        m = min(n, lo + CHUNK) - lo
        ta = np.empty(CHUNK, np.uint64)
        flag = np.int64(0)
        for j in range(m):
            kk, iv, iu, r, c, outside = _sample_at(kvurc, lo + j, dims, nsl1)
            flag |= outside
            lv, lu, lt, ls = meta[kk, 4], meta[kk, 5], meta[kk, 6], meta[kk, 7]
            t = meta[kk, 0] + (((iv >> lv) * meta[kk, 1] + (iu >> lu)) * meta[kk, 2]
                               + (r >> lt)) * meta[kk, 3] + (c >> ls)
            off = (((((iv & ((1 << lv) - 1)) << lu) | (iu & ((1 << lu) - 1))) << lt
                    | (r & ((1 << lt) - 1))) << ls) | (c & ((1 << ls) - 1))
            ta[j] = (np.uint64(t) << np.uint64(16)) | np.uint64(off)  # tiles hold < 2**16
            prefetch(idx, np.uint64(t))
        if flag < 0:
            bad[0] = lo
            continue
        for j in range(m):
            kk = np.uint64(kvurc[lo + j, 0])
            sh = np.uint64(meta[kk, 4] + meta[kk, 5] + meta[kk, 6] + meta[kk, 7])
            a = (np.uint64(idx[ta[j] >> np.uint64(16)]) << sh) + (ta[j] & np.uint64(0xFFFF))
            ta[j] = a
            prefetch(cb, a)
        for j in range(m):
            out[lo + j] = cb[ta[j]]
    return out


@nb.njit(parallel=True, cache=True)
def _fetch_many_pow2_uniform(stamp: Any, idx: Any, cb: Any, meta: Any, sk: int, kvurc: Any,
                             dims: Any, bad: Any, out: Any) -> Any:
    """:func:`_fetch_many_pow2` where every slab has one shape (:func:`slab_stride`): the
    tile shifts and strides read once, slab ``k``'s indices at ``k * sk`` past slab 0's."""
    n = kvurc.shape[0]
    lim = (dims.shape[0] - 1, dims[0, 0] - 1, dims[0, 1] - 1, dims[0, 2] - 1, dims[0, 3] - 1)
    o0, nut, ntt, nst = meta[0, 0], meta[0, 1], meta[0, 2], meta[0, 3]
    lv, lu, lt, ls = meta[0, 4], meta[0, 5], meta[0, 6], meta[0, 7]
    mv, mu, mt, ms = (1 << lv) - 1, (1 << lu) - 1, (1 << lt) - 1, (1 << ls) - 1
    sh = np.uint64(lv + lu + lt + ls)
    for ch in nb.prange((n + CHUNK - 1) // CHUNK):
        lo = ch * CHUNK
        m = min(n, lo + CHUNK) - lo
        ta = np.empty(CHUNK, np.uint64)
        off = np.empty(CHUNK, np.uint64)
        flag = np.int64(0)
        for j in range(m):
            k, iv, iu, r, c, outside = _sample_one_shape(kvurc, lo + j, lim)
            flag |= outside
            t = o0 + k * sk + (((iv >> lv) * nut + (iu >> lu)) * ntt + (r >> lt)) * nst + (c >> ls)
            ta[j] = np.uint64(t)
            off[j] = np.uint64((((((iv & mv) << lu) | (iu & mu)) << lt | (r & mt)) << ls) | (c & ms))
            prefetch(idx, np.uint64(t))
        if flag < 0:
            bad[0] = lo
            continue
        for j in range(m):
            a = (np.uint64(idx[ta[j]]) << sh) + off[j]
            ta[j] = a
            prefetch(cb, a)
        for j in range(m):
            out[lo + j] = cb[ta[j]]
    return out


@nb.njit(inline="always", cache=True)
def _sample_one_shape(kvurc: Any, i: int, lim: Any) -> tuple[Any, ...]:
    """Row ``i`` of ``kvurc`` as ``(k, iv, iu, row, col, outside)`` for slabs of one shape:
    ``lim = (n_slabs - 1, NV - 1, NU - 1, NT - 1, NS - 1)``; ``outside``'s sign bit is set
    when the sample lies outside (branch-free sign tests, as :func:`_sample_at`)."""
    k, iv, iu, r, c = kvurc[i, 0], kvurc[i, 1], kvurc[i, 2], kvurc[i, 3], kvurc[i, 4]
    outside = (k | (lim[0] - k) | iv | (lim[1] - iv) | iu | (lim[2] - iu) | r | (lim[3] - r)
               | c | (lim[4] - c))
    return k, iv, iu, r, c, outside


@nb.njit(parallel=True, cache=True)
def _fetch_many_cells_uniform(stamp: Any, c22: Any, cell: Any, cb: Any, cm: Any, ph: Any,
                              sk: int, kvurc: Any, dims: Any, bad: Any, out: Any) -> Any:
    """:func:`_fetch_many_cells` where every slab has one shape (:func:`slab_stride`): the
    cell table's entries read once (but the phase image's width, per slab), slab ``k``'s
    cells at ``k * sk`` past slab 0's, and for ``c22`` (not None: ``fetch_vqpc22``'s 2 x 2
    cells and tiles) constant shifts. Per sample the address pass then reads only its
    coordinates, which measured 1.2-1.3x the per-slab form."""
    n = kvurc.shape[0]
    nsl1 = dims.shape[0] - 1
    lim = (nsl1, dims[0, 0] - 1, dims[0, 1] - 1, dims[0, 2] - 1, dims[0, 3] - 1)
    o0, nu, ncs, nsc = cm[0, 0], cm[0, 1], cm[0, 10], cm[0, 3]
    lt, ls, tm, lS, sm = cm[0, 4], cm[0, 5], cm[0, 7], cm[0, 8], cm[0, 9]
    for ch in nb.prange((n + CHUNK - 1) // CHUNK):
        lo = ch * CHUNK
        m = min(n, lo + CHUNK) - lo
        ca = np.empty(CHUNK, np.uint64)
        off = np.empty(CHUNK, np.uint64)
        flag = np.int64(0)
        for j in range(m):
            k, iv, iu, r, c, outside = _sample_one_shape(kvurc, lo + j, lim)
            flag |= outside
            view = o0 + k * sk + (iv * nu + iu) * ncs
            w = cm[min(max(k, 0), nsl1), 6]  # the phase image's width: per slab
            if c22 is None:
                x = np.uint64(view + (r >> lt) * nsc + (c >> ls))
                off[j] = np.uint64(((((r & tm) << lS) | (c & sm)) << 32) | (r * w + c))
            else:
                x = np.uint64(view + (r >> 1) * nsc + (c >> 1))
                off[j] = np.uint64(((((r & 1) << 1) | (c & 1)) << 32) | (r * w + c))
            ca[j] = x
            prefetch(cell, x)
        if flag < 0:
            bad[0] = lo
            continue
        for j in range(m):
            a = off[j] + cell[ca[j]]
            off[j] = a
            prefetch(ph, a & M32)
        for j in range(m):
            a = off[j]
            out[lo + j] = lanes_to_packed(ph[a & M32] + cb[a >> np.uint64(32)])
    return out


@nb.njit(parallel=True, cache=True)
def _fetch_many_warp_uniform(stamp: Any, ph: Any, ptr: Any, pw: Any, sk: int, kvurc: Any,
                             dims: Any, bad: Any, out: Any) -> Any:
    """:func:`_fetch_many_warp` for :func:`fetch_pw` where every slab has one shape
    (:func:`slab_stride`): the pointer table's entries read once, slab ``k``'s pointers at
    ``k * sk`` past slab 0's."""
    n = kvurc.shape[0]
    nsl1 = dims.shape[0] - 1
    lim = (nsl1, dims[0, 0] - 1, dims[0, 1] - 1, dims[0, 2] - 1, dims[0, 3] - 1)
    p0, nu, ntb, nsb, lb = pw[0, 0], pw[0, 1], pw[0, 2], pw[0, 3], pw[0, 5]
    for ch in nb.prange((n + CHUNK - 1) // CHUNK):
        lo = ch * CHUNK
        m = min(n, lo + CHUNK) - lo
        ba = np.empty(CHUNK, np.int64)
        lin = np.empty(CHUNK, np.int64)
        flag = np.int64(0)
        for j in range(m):
            k, iv, iu, r, c, outside = _sample_one_shape(kvurc, lo + j, lim)
            flag |= outside
            b = p0 + k * sk + ((iv * nu + iu) * ntb + (r >> lb)) * nsb + (c >> lb)
            ba[j] = b
            prefetch(ptr, np.uint64(b))
            lin[j] = r * pw[min(max(k, 0), nsl1), 4] + c  # phase image width: per slab
        if flag < 0:
            bad[0] = lo
            continue
        for j in range(m):
            b = np.int64(ptr[np.uint64(ba[j])]) + lin[j]
            ba[j] = b
            prefetch(ph, np.uint64(b))
        for j in range(m):
            out[lo + j] = lanes_to_packed(ph[np.uint64(ba[j])])
    return out


def slab_stride(table: NDArray[np.int64], dims: NDArray[np.int64],
                width_col: int | None = None) -> int | None:
    """How far apart consecutive slabs' entries start in a per-slab table whose column 0
    is each slab's offset (cells' ``cm``, the warp's ``pw``, a pow2 stage's ``meta``), where
    every slab has one shape, the other columns agree (but ``width_col``, the phase image's
    width, which the disparity range pads per slab) and the offsets are evenly spaced: the
    one-shape loops hoist the table then. Else None."""
    same = np.delete(table, [0] if width_col is None else [0, width_col], axis=1)
    if not (dims == dims[:1]).all() or not (same == same[:1]).all():
        return None
    if len(table) == 1:
        return 0
    d = np.diff(table[:, 0])
    return int(d[0]) if (d == d[0]).all() else None


def _pow2_logs(m4: NDArray[np.int64]) -> NDArray[np.int64] | None:
    strides = [int(m4[1, 0] - m4[0, 0]) if len(m4) > 1 else 1, *map(int, m4[0, 1:4])]
    if all(v > 0 and v & (v - 1) == 0 for v in strides):
        return np.array([v.bit_length() - 1 for v in strides], np.int64)
    return None


def out_array(out: Any, n: int) -> NDArray[np.uint32]:
    """``out`` checked to take ``n`` packed samples, or a new array where it is None."""
    if out is None:
        return np.empty(n, dtype=np.uint32)
    if (not isinstance(out, np.ndarray) or out.dtype != np.uint32 or out.shape != (n,)
            or not out.flags.c_contiguous or not out.flags.writeable):
        got = (f"{out.dtype} {out.shape}{'' if out.flags.c_contiguous else ', not contiguous'}"
               f"{'' if out.flags.writeable else ', read-only'}"
               if isinstance(out, np.ndarray) else type(out).__name__)
        raise ValueError(f"out must be a writable, contiguous ({n},) uint32 array (one packed "
                         f"sample per row of the samples), got {got}")
    return out


def fetch_many(fetch: Any, src: Any, kvurc: Any, dims: Any, check: bool = True,
               out: NDArray[np.uint32] | None = None) -> NDArray[np.uint32]:
    """Fetch samples at ``kvurc`` (N, 5) ``(k, iv, iu, row, col)`` -> (N,) packed uint32,
    with a packed-RGB ``fetch`` and its ``src``; ``dims`` (n_slabs, 4) the slab shapes.
    Raises IndexError (naming one offending row) if any sample lies outside its slab;
    ``check=False`` skips that test for coordinates known to be inside (outside ones then
    read arbitrary memory); the paper's layouts always test, at little cost. ``out``: a
    writable, contiguous (N,) uint32 array to fill and return instead of a new one (for
    callers that fetch batches of one size repeatedly); after an IndexError its contents
    are unspecified."""
    q = np.asarray(kvurc)
    if q.ndim != 2 or q.shape[1] != 5 or not np.issubdtype(q.dtype, np.integer):
        raise IndexError(f"samples must be an (N, 5) integer array (k, iv, iu, row, col), "
                         f"got {q.dtype} {q.shape}")
    q = np.ascontiguousarray(q, np.int64)
    dims = np.ascontiguousarray(dims, np.int64)
    res = out_array(out, len(q))
    uniform = bool((dims == dims[:1]).all())
    bad = np.full(1, -1, np.int64)  # chunked loops: the first row of a chunk with a sample outside
    chunked = True
    if uniform and (fetch is fetch_vq_2222 or fetch is fetch_vq_1122):
        # bounds always tested here: it costs little next to the two gathers
        idx, cb, m4 = src
        two_d = np.zeros(0, np.int64) if fetch is fetch_vq_1122 else None
        _fetch_many_two_loads(_stamp(), two_d, _pow2_logs(m4), idx, cb, m4, q, dims, bad, res)
    elif fetch is fetch_vq_pow2:
        idx, cb, meta = src
        sk = slab_stride(meta, dims)
        if sk is None:
            _fetch_many_pow2(_stamp(), idx, cb, meta, q, dims, bad, res)
        else:
            _fetch_many_pow2_uniform(_stamp(), idx, cb, meta, sk, q, dims, bad, res)
    elif fetch is fetch_vqpc or fetch is fetch_vqpc22:
        cell, cb, cm, ph = src
        sk = slab_stride(cm, dims, 6)
        if sk is None:
            _fetch_many_cells(_stamp(), cell, cb, cm, ph, q, dims, bad, res)
        else:
            c22 = np.zeros(0, np.int64) if fetch is fetch_vqpc22 else None
            _fetch_many_cells_uniform(_stamp(), c22, cell, cb, cm, ph, sk, q, dims, bad, res)
    elif fetch is fetch_pw or fetch is fetch_vqpw or fetch is fetch_vqpw2222:
        ph, ptr, pw = src[-3:]
        sk = slab_stride(pw, dims, 4) if fetch is fetch_pw else None
        if sk is not None:
            _fetch_many_warp_uniform(_stamp(), ph, ptr, pw, sk, q, dims, bad, res)
        elif fetch is fetch_pw:
            _fetch_many_warp(_stamp(), None, None, None, ph, ptr, pw, q, dims, bad, res)
        else:
            idx, cb, m3 = src[:3]
            _fetch_many_warp(_stamp(), idx, cb, m3, ph, ptr, pw, q, dims, bad, res)
    else:
        chunked = False
        bad[0] = _first_outside(q, dims) if len(q) and check else -1  # uneven slabs: a pass
        if bad[0] < 0:
            _fetch_many(tagged_src(Packed(fetch, tuple(src))), q, res)
    i = int(bad[0])
    if i >= 0 and chunked:  # the offending row inside the reported chunk
        i += _first_outside(q[i:i + CHUNK], dims)
    if i >= 0:
        raise IndexError(f"sample row {i}, (k, iv, iu, row, col) = {tuple(q[i].tolist())}, lies "
                         f"outside its slab (slab shapes (NV, NU, NT, NS): {dims.tolist()})")
    return res


@dataclass(frozen=True)
class Packed:
    """A fetch returning packed RGB with its data, in the shape ``tagged_src`` reads."""

    numba_fetch: Any
    numba_src: tuple[Any, ...]
    numba_fetch_lanes: bool = False



def decode_slab_packed(fetch: Any, src: tuple[Any, ...], k: int,
                       shape: tuple[int, int, int, int]) -> NDArray[np.uint32]:
    """Slab ``k`` (``shape`` ``(NV, NU, NT, NS)``) fully decoded by the packed-RGB ``fetch``
    on ``src``: ``(NV, NU, NT, NS)`` uint32 ``r | g << 8 | b << 16``."""
    nv, nu, nt, ns = shape
    return _decode_slab(tagged_src(Packed(fetch, tuple(src))), k, nv, nu, nt, ns)
