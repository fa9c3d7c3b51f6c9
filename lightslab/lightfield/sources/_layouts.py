"""The table of fetch layouts: the numba form a :class:`~._vq.VQSource` is read in.

Each layout names a fetch kernel and how its data (``src``) is built from the stages. A
source is read in the first layout of :data:`LAYOUTS` whose ``when`` holds and whose data
can be built (``data`` returns None where the layout's memory budget refuses it), so the
table's order is the order of preference: fastest first. The renderer reads the
``lanes_fetch`` form where there is one (lanes ``r | g << 16 | b << 32``: no spreading per
fetched sample); decoding and random access read the packed ``fetch``.

The generic tables (:attr:`LayoutBuild.tables`) and ``meta`` rows are those described in
:mod:`._vq`; each layout's own ``src`` and ``meta`` are documented with its fetch.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from functools import cached_property
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .._slab import LightSlab
from ._cells import fetch_vqpc, fetch_vqpc22, fetch_vqpc22_lanes, fetch_vqpc_lanes
from ._lanes import LANE_BIAS
from ._prediction import ViewPrediction
from ._predictive import (
    fetch_pw,
    fetch_pw_lanes,
    fetch_vqp,
    fetch_vqp1_pow2,
    fetch_vqp1_pow2_lanes,
    fetch_vqpw,
    fetch_vqpw2222,
    fetch_vqpw2222_lanes,
    fetch_vqpw_lanes,
)
from ._stage import Tile, VQStage, axis_table, tiled_grid_shape
from ._vqkernels import (
    fetch_vq,
    fetch_vq2_2222,
    fetch_vq2_pow2,
    fetch_vq_1122,
    fetch_vq_2222,
    fetch_vq_multi,
    fetch_vq_pow2,
)

# Two-stage 2x2x2x2 sources whose K1 * K2 * 16 codeword samples fit this (4 bytes each:
# 16 MiB) are read through one product codebook (see LayoutBuild.product_2222).
PRODUCT_CODEBOOK_MAX = 1 << 22

Parts = tuple[Any, ...]
Shifts = Callable[[int, int], tuple[NDArray[np.int64], NDArray[np.int64]]]


@dataclass
class LayoutBuild:
    """What the layouts are built from: the source's slabs, stages and prediction, its
    shift tables (``shifts(j, k)``), and the two forms of the prediction that cost memory,
    ``warp_parts()`` (the warped prediction, or None beyond its budget) and
    ``cell_parts(warp)`` (cells, or None beyond theirs). Every part is built at most once,
    when a layout first asks for it."""

    slabs: list[LightSlab]
    stages: list[VQStage]
    prediction: ViewPrediction | None
    shifts: Shifts
    warp_parts: Callable[[], Parts | None]
    cell_parts: Callable[[Parts], Parts | None]

    # -- facts the layouts choose on ---------------------------------------------------
    @property
    def n_stages(self) -> int:
        return len(self.stages)

    @property
    def predicted(self) -> bool:
        return self.prediction is not None

    def tiles_are(self, tile: Tile) -> bool:
        return all(st.tile == tile for st in self.stages)

    @cached_property
    def pow2_unsheared(self) -> bool:
        """Every stage's tile edges are powers of two and no view is shifted."""
        for j, st in enumerate(self.stages):
            if any(t & (t - 1) for t in st.tile):
                return False
            for k in range(len(self.slabs)):
                sr, sc = self.shifts(j, k)
                if sr.any() or sc.any():
                    return False
        return True

    @property
    def pow2_one_stage(self) -> bool:
        return self.n_stages == 1 and self.pow2_unsheared

    # -- parts ---------------------------------------------------------------------------
    @cached_property
    def tables(self) -> tuple[NDArray[Any], NDArray[np.int64], NDArray[Any], NDArray[np.int64]]:
        """``(idx, tab, cb, meta)``: every stage's indices, per-axis tables, codebooks and
        ``meta`` rows (:mod:`._vq`). ``cb`` is packed uint32 for one stage without
        prediction, biased lanes (int64) otherwise."""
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
                    axis_table(nv, V, NUt * NTt * NSt, U * T * S),
                    axis_table(nu, U, NTt * NSt, T * S),
                    axis_table(NTt * T, T, NSt, S),
                    axis_table(NSt * S, S, 1, 1),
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
        return idx, tab, cb, meta

    @property
    def n_slabs_array(self) -> NDArray[np.int64]:
        return np.array([len(self.slabs)], np.int64)

    @cached_property
    def warp(self) -> Parts | None:
        """The warped prediction (one residual stage only), or None."""
        return self.warp_parts() if self.predicted and self.n_stages == 1 else None

    @cached_property
    def cells(self) -> Parts | None:
        """Cells on the warped prediction (one power-of-two unsheared stage), or None."""
        if self.warp is None or not self.pow2_one_stage:
            return None
        return self.cell_parts(self.warp)

    @property
    def cells_2x2(self) -> bool:
        """Cells of 2 x 2 st samples in 2 x 2 tiles (:func:`fetch_vqpc22`'s constants)."""
        return self.cells is not None and bool((self.cells[2][:, [4, 5, 7, 8, 9]] == 1).all())

    @cached_property
    def pred_parts(self) -> Parts:
        """The four-tap prediction's arrays (:meth:`ViewPrediction.numba_parts`)."""
        assert self.prediction is not None
        return self.prediction.numba_parts(self.slabs)

    def tile_strides(self, tile: Tile) -> NDArray[np.int64]:
        """Per slab ``(idx_offset, tile stride of iv, of iu, of row)`` of stage 1 (the
        constant-shift fetches' metadata; column stride 1)."""
        meta = self.tables[3]
        m4 = np.zeros((len(self.slabs), 4), dtype=np.int64)
        for k, slab in enumerate(self.slabs):
            g = tiled_grid_shape(slab.shape, tile, *self.shifts(0, k))
            m4[k] = (meta[k, 0], g[1] * g[2] * g[3], g[2] * g[3], g[3])
        return m4

    @cached_property
    def pow2_meta(self) -> NDArray[np.int64]:
        """Per stage and slab ``(idx_offset, NUt, NTt, NSt, log2 V, U, T, S, cb_offset)``."""
        meta = self.tables[3]
        n_slabs = len(self.slabs)
        m3 = np.zeros((len(self.stages) * n_slabs, 9), dtype=np.int64)
        for j, st in enumerate(self.stages):
            logs = [int(t).bit_length() - 1 for t in st.tile]
            for k, slab in enumerate(self.slabs):
                g = tiled_grid_shape(slab.shape, st.tile, *self.shifts(j, k))
                r = j * n_slabs + k
                m3[r] = (meta[r, 0], g[1], g[2], g[3], *logs, meta[r, 7])
        return m3

    def one_stage_pow2_meta(self) -> NDArray[np.int64]:
        """Per slab ``(idx_offset, NUt, NTt, NSt, log2 V, U, T, S)`` (:func:`fetch_vq_pow2`)."""
        meta = self.tables[3]
        st = self.stages[0]
        logs = [int(t).bit_length() - 1 for t in st.tile]
        m2 = np.zeros((len(self.slabs), 8), dtype=np.int64)
        for k, slab in enumerate(self.slabs):
            g = tiled_grid_shape(slab.shape, st.tile, *self.shifts(0, k))
            m2[k] = (meta[k, 0], g[1], g[2], g[3], *logs)
        return m2

    def strides_2222(self) -> NDArray[np.int64]:
        """``meta`` of the 2x2x2x2 fetches: stage 1's strides, then stage 2's index and
        codebook offsets (two stages)."""
        meta = self.tables[3]
        n_slabs = len(self.slabs)
        m4 = np.zeros((n_slabs, 6), dtype=np.int64)
        m4[:, :4] = self.tile_strides((2, 2, 2, 2))
        if self.n_stages == 2:
            m4[:, 4] = meta[n_slabs:2 * n_slabs, 0]
            m4[:, 5] = meta[n_slabs:2 * n_slabs, 7]
        return m4

    @property
    def product_fits(self) -> bool:
        K1, K2 = (st.n_codewords for st in self.stages)
        return K1 * K2 * 16 <= PRODUCT_CODEBOOK_MAX

    def product_2222(self) -> Parts:
        """Two small stages as one: every (codeword 1, codeword 2) sum, clamped and packed,
        so a fetch is the one-stage fetch (one index, one codeword load) on index
        ``i1 * K2 + i2``. Decodes exactly what the two-stage fetch decodes."""
        s1, s2 = self.stages
        K2 = s2.n_codewords
        tot = s1.codebook.astype(np.int32)[:, None] + s2.codebook.astype(np.int32)[None, :]
        c = np.clip(tot, 0, 255).astype(np.uint32).reshape(-1, 16, 3)
        cb = c[..., 0] | (c[..., 1] << 8) | (c[..., 2] << 16)
        parts, m = [], self.strides_2222()[:, :4].copy()
        off = 0
        for k in range(len(self.slabs)):
            comb = s1.indices[k].astype(np.uint32) * np.uint32(K2) + s2.indices[k].astype(np.uint32)
            parts.append(comb.ravel())
            m[k, 0] = off
            off += comb.size
        return np.concatenate(parts), cb.reshape(-1).astype(np.uint32), m

    def residual_pow2(self) -> Parts:
        """``(idx, cb, meta)`` of power-of-two unsheared stages as :func:`fetch_vq2_pow2`
        reads them (biased lanes)."""
        idx, _, cb, _ = self.tables
        return idx, cb.astype(np.int64), self.pow2_meta


@dataclass(frozen=True)
class FetchLayout:
    """One numba form: ``fetch`` (packed RGB; what decoding and random access read) with
    the data ``data(build)`` builds when ``when(build)`` holds. ``lanes_fetch``: the fetch
    the renderer reads instead, returning lanes (None: the renderer spreads ``fetch``'s
    packed values); with ``lanes_codebook`` it reads the same data with the codebook
    (``src[1]``) converted from packed to lanes, else the same data as it is."""

    fetch: Any
    lanes_fetch: Any | None
    lanes_codebook: bool
    when: Callable[[LayoutBuild], bool]
    data: Callable[[LayoutBuild], Parts | None]


def _warped(b: LayoutBuild) -> Parts:
    """The residual stage as :func:`fetch_vq2_pow2` reads it, then the warped prediction."""
    assert b.warp is not None
    return (*b.residual_pow2(), *b.warp)


def _packed_u32(b: LayoutBuild) -> tuple[NDArray[Any], NDArray[np.uint32]]:
    idx, _, cb, _ = b.tables
    return idx, cb.astype(np.uint32)


#: Every layout in order of preference (the first that applies and builds is read).
LAYOUTS: dict[str, FetchLayout] = {
    # -- predictive: prediction plus one residual stage, or several ------------------------
    # the warp mode: an all-zero residual stage is not read at all (a pointer and a pixel)
    "prediction_only": FetchLayout(
        fetch_pw, fetch_pw_lanes, False,
        lambda b: b.warp is not None and not b.stages[0].codebook.any(),
        lambda b: b.warp),
    # cells: 2 x 2 st cells and tiles, constant shifts (the usual 2x2x2x2 and 4x4x2x2 tiles)
    "cells_2x2": FetchLayout(
        fetch_vqpc22, fetch_vqpc22_lanes, False,
        lambda b: b.cells_2x2,
        lambda b: b.cells),
    "cells": FetchLayout(
        fetch_vqpc, fetch_vqpc_lanes, False,
        lambda b: b.cells is not None,
        lambda b: b.cells),
    # the warped prediction where its cells outgrow the budget
    "warped_2222": FetchLayout(
        fetch_vqpw2222, fetch_vqpw2222_lanes, False,
        lambda b: b.warp is not None and b.pow2_one_stage and b.tiles_are((2, 2, 2, 2)),
        _warped),
    "warped_pow2": FetchLayout(
        fetch_vqpw, fetch_vqpw_lanes, False,
        lambda b: b.warp is not None and b.pow2_one_stage,
        _warped),
    # the four-tap prediction where the warped form outgrows its budget, or several stages
    "four_tap_pow2": FetchLayout(
        fetch_vqp1_pow2, fetch_vqp1_pow2_lanes, False,
        lambda b: b.predicted and b.pow2_one_stage,
        lambda b: (*b.residual_pow2(), *b.pred_parts)),
    "four_tap": FetchLayout(
        fetch_vqp, None, False,
        lambda b: b.predicted,
        lambda b: (b.tables[0], b.tables[2].astype(np.int64), b.tables[1], b.tables[3],
                   b.n_slabs_array, *b.pred_parts)),
    # -- no prediction -------------------------------------------------------------------
    # the paper's unsheared 2x2x2x2 tiles, one stage (the renderer's hot path)
    "paper_2222": FetchLayout(
        fetch_vq_2222, fetch_vq_2222, True,
        lambda b: not b.predicted and b.pow2_one_stage and b.tiles_are((2, 2, 2, 2)),
        lambda b: (*_packed_u32(b), b.strides_2222())),
    # two small 2x2x2x2 stages fused at load into one product codebook
    "product_2222": FetchLayout(
        fetch_vq_2222, fetch_vq_2222, True,
        lambda b: (not b.predicted and b.n_stages == 2 and b.pow2_unsheared
                   and b.tiles_are((2, 2, 2, 2)) and b.product_fits),
        lambda b: b.product_2222()),
    "two_stage_2222": FetchLayout(
        fetch_vq2_2222, None, False,
        lambda b: (not b.predicted and b.n_stages == 2 and b.pow2_unsheared
                   and b.tiles_are((2, 2, 2, 2))),
        lambda b: (b.tables[0], b.tables[2].astype(np.int64), b.strides_2222())),
    # the paper's 2D tiles (2 x 2 st pixels), one stage
    "paper_1122": FetchLayout(
        fetch_vq_1122, fetch_vq_1122, True,
        lambda b: not b.predicted and b.pow2_one_stage and b.tiles_are((1, 1, 2, 2)),
        lambda b: (*_packed_u32(b), b.tile_strides((1, 1, 2, 2)))),
    # unsheared power-of-two tiles: shifts and masks
    "pow2": FetchLayout(
        fetch_vq_pow2, fetch_vq_pow2, True,
        lambda b: not b.predicted and b.pow2_one_stage,
        lambda b: (*_packed_u32(b), b.one_stage_pow2_meta())),
    "two_stage_pow2": FetchLayout(
        fetch_vq2_pow2, None, False,
        lambda b: not b.predicted and b.n_stages == 2 and b.pow2_unsheared,
        lambda b: b.residual_pow2()),
    # any tile and shear: table subscripting
    "tables": FetchLayout(
        fetch_vq, None, False,
        lambda b: not b.predicted and b.n_stages == 1,
        lambda b: (*_packed_u32(b), b.tables[1], b.tables[3])),
    "multi_stage_tables": FetchLayout(
        fetch_vq_multi, None, False,
        lambda b: not b.predicted,
        lambda b: (b.tables[0], b.tables[2].astype(np.int64), b.tables[1], b.tables[3],
                   b.n_slabs_array)),
}


def choose_layout(build: LayoutBuild) -> tuple[str, FetchLayout, Parts]:
    """The first layout of :data:`LAYOUTS` that applies to ``build`` and builds."""
    for name, layout in LAYOUTS.items():
        if layout.when(build):
            parts = layout.data(build)
            if parts is not None:
                return name, layout, parts
    raise AssertionError("no fetch layout applies")  # the last one always does


def lanes_parts(layout: FetchLayout, parts: Parts) -> Parts:
    """The renderer's data for ``layout``: ``parts`` with the codebook as lanes where the
    layout stores it packed (``lanes_codebook``), else ``parts`` as they are."""
    if not layout.lanes_codebook:
        return parts
    idx, cb, meta = parts
    c = cb.astype(np.uint64)
    lanes = (c & 0xFF) | ((c & 0xFF00) << np.uint64(8)) | ((c & 0xFF0000) << np.uint64(16))
    return (idx, lanes, meta)
