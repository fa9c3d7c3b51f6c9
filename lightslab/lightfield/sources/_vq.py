"""Vector-quantised light fields: the paper's stage-2 dequantisation (section 4.3) as a
:class:`~._dispatch.SampleSource`.

Data model
----------
A :class:`VQSource` holds one or more *stages* (:class:`~._stage.VQStage`). Each stage
partitions every slab into tiles of ``tile = (V, U, T, S)`` samples (along ``iv``, ``iu``,
st ``row``, st ``col``) and keeps one codebook index per tile. Stage ``j``'s codebook holds,
for every codeword and every sample position inside the tile, the decoded RGB value in
*sample space* (``(K, V*U*T*S, 3)`` integers; any colour transform or chroma subsampling used
in training is already undone, so a fetch never converts colour). A sample's value is the
sum over stages of the addressed codeword samples, clamped to 0..255 (one stage: the paper's
VQ; several: residual multi-stage VQ). Predictive VQ adds a view prediction
(:class:`~._prediction.ViewPrediction`) to the residual stages.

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

Generic tables: ``meta[j * n_slabs + k] = (idx_offset, tab_v, tab_u, tab_t, tab_s, shift_v,
shift_u, cb_offset, n)`` (int64; offsets into ``idx``, ``tab`` and ``cb``; ``n`` samples per
tile); several stages' ``cb`` is int64 with 16-bit lanes ``(r + 1024) | (g + 1024) << 16 |
(b + 1024) << 32`` per stage (:mod:`._lanes`), added over stages, then unbiased and clamped.

Numba layouts
-------------
How a source is read (its fetch kernel and that kernel's data) is chosen from the table
:data:`~._layouts.LAYOUTS`, fastest first: the paper's tiles with constant shifts
(:mod:`._vqkernels`), power-of-two tiles with shifts and masks, table subscripting for any
tile and shear; for predictive VQ the cells (:mod:`._cells`), the warped prediction or the
four-tap model (:mod:`._predictive`), within the memory budget :func:`warp_budget`.
:attr:`VQSource.fetch_layout` names the layout a source is read in.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .._lightfield import LightField
from .._quad import GeometryError
from .._slab import LightSlab
from ._batch import decode_slab_packed, fetch_many
from ._cells import build_cells
from ._lanes import MAX_STAGES, unpack_rgb
from ._layouts import FetchLayout, LayoutBuild, Parts, choose_layout, lanes_parts
from ._prediction import ViewPrediction
from ._stage import MAX_TILE_SAMPLES, VQStage, tiled_grid_shape

# The warped prediction (prefiltered phase images) is built while it takes no more memory
# than the raw samples would in the renderer's form (8 bytes each), or than a small floor
# (light fields this small never run short of memory).
WARP_BYTES_PER_SAMPLE = 8
WARP_MIN_BUDGET = 256 << 20


def warp_budget(n_samples: int) -> int:
    """Bytes the warped prediction of a light field of ``n_samples`` may take."""
    return max(WARP_BYTES_PER_SAMPLE * n_samples, WARP_MIN_BUDGET)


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
        """Stage ``j``'s st shifts of slab ``k``'s views: ``(shift_row (NV,), shift_col
        (NU,))``, zeros for unsheared tiles."""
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
    def _layout(self) -> tuple[str, FetchLayout, Parts]:
        """The first layout of :data:`~._layouts.LAYOUTS` this source can be read in, and
        its data (built once, on first use)."""
        return choose_layout(LayoutBuild(list(self.slabs), list(self.stages), self.prediction,
                                         self.shifts, self._warp_parts, self._cell_parts))

    @property
    def fetch_layout(self) -> str:
        """Name of the numba layout this source is read in (a key of
        :data:`~._layouts.LAYOUTS`, e.g. ``"paper_2222"`` or ``"cells_2x2"``)."""
        return self._layout[0]

    def _warp_parts(self) -> tuple[Any, ...] | None:
        """The prediction's warped form, or None where it would outgrow :func:`warp_budget`
        (quarter-pixel files with dense references or large shifts) or 32-bit pointers: the
        four-tap form is read instead, the same values, slower."""
        assert self.prediction is not None
        return self.prediction.warp_parts(self.slabs, warp_budget(self.n_samples))

    def _cell_parts(self, warp: tuple[Any, ...]) -> tuple[Any, ...] | None:
        """``(cell, cb, cm, ph)`` read by :func:`~._cells.fetch_vqpc` on the warped
        prediction ``warp``, or None where the phase images and the cells together outgrow
        :func:`warp_budget` (:func:`~._cells.build_cells`)."""
        assert self.prediction is not None
        return build_cells(self.stages[0], self.prediction, list(self.slabs), warp,
                           warp_budget(self.n_samples))

    # -- the SampleSource protocol (what the renderer reads) ---------------------------
    @property
    def packed_fetch(self) -> Any:
        """``fetch`` returning packed uint32 ``r | g << 8 | b << 16`` (with
        :attr:`packed_src`); decoding and random-access tests use this form."""
        return self._layout[1].fetch

    @property
    def packed_src(self) -> tuple[Any, ...]:
        return self._layout[2]

    @property
    def numba_fetch_lanes(self) -> bool:
        """True when :attr:`numba_fetch` returns uint64 lanes ``r | g << 16 | b << 32``
        (the renderer's blending form: the one-stage power-of-two paths, and two stages fused
        into one product codebook, store their codebook so, which saves spreading every
        fetched sample; one-stage predictive power-of-two files compute lanes anyway)."""
        return self._layout[1].lanes_fetch is not None

    @cached_property
    def _lanes_src(self) -> tuple[Any, ...]:
        return lanes_parts(self._layout[1], self._layout[2])

    @property
    def numba_fetch(self) -> Any:
        layout = self._layout[1]
        return layout.lanes_fetch if layout.lanes_fetch is not None else layout.fetch

    @property
    def numba_src(self) -> tuple[Any, ...]:
        return self._lanes_src if self.numba_fetch_lanes else self._layout[2]

    # -- full decode ---------------------------------------------------------------------
    def decode_slab_packed(self, k: int) -> NDArray[np.uint32]:
        """Slab ``k`` fully dequantised, packed RGB ``(NV, NU, NT, NS)`` uint32 (the same
        ``fetch`` code and data as the renderer reads, so both always agree)."""
        return decode_slab_packed(self.packed_fetch, self.packed_src, k, self.slabs[k].shape)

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

    def fetch_many(self, kvurc: NDArray[np.int64], check: bool = True,
                   out: NDArray[np.uint32] | None = None) -> NDArray[np.uint32]:
        """Random access: packed RGB ``r | g << 8 | b << 16`` of samples ``kvurc`` (N, 5)
        ``(k, iv, iu, row, col)``, on all cores. IndexError for samples outside a slab;
        ``check=False`` trusts the coordinates (faster; outside ones read arbitrary memory).
        ``out``: a writable, contiguous (N,) uint32 array to fill and return (repeated
        callers save the allocation; ValueError if it does not fit)."""
        dims = np.array([s.shape for s in self.slabs], dtype=np.int64)
        return fetch_many(self.packed_fetch, self.packed_src, kvurc, dims, check, out)
