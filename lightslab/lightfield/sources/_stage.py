"""One VQ stage: its tile shape, codebook and per-slab indices, and the tiled grid the
indices address (see :mod:`._vq` for the tile addressing)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

Tile = tuple[int, int, int, int]  # (V, U, T, S): samples along iv, iu, st row, st col
MAX_TILE_SAMPLES = 65535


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


def axis_table(n: int, size: int, stride_tiles: int, stride_off: int) -> NDArray[np.int64]:
    """Subscript table of one axis of ``n`` positions in tiles of ``size``: entry ``i`` is
    ``(tile_i * stride_tiles) << 16 | offset_i * stride_off`` (see :mod:`._vq`)."""
    i = np.arange(n, dtype=np.int64)
    return ((i // size) * stride_tiles << 16) | ((i % size) * stride_off)

