"""Light field <-> tile vectors (the paper's partition of section 4.1).

A slab's samples ``(NV, NU, NT, NS, 3)`` are placed in the stage's *tiled grid* (each view
shifted by ``shift_row[iv]``, ``shift_col[iu]`` st pixels, zero for unsheared tiles), padded
by edge replication to whole tiles of ``(V, U, T, S)`` samples, and split into tiles in
row-major tile order; each tile's samples are in ``(V, U, T, S)`` row-major order, RGB last,
as :mod:`lightslab.lightfield.sources` addresses them.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from lightslab.lightfield import Tile, tiled_grid_shape


def parse_tile(text: str) -> Tile:
    """``"UxVxTxS"`` (the CLI's order, uv first) -> ``(V, U, T, S)`` array-axis order.

    The CLI names the tile as U x V x T x S samples (along u, v, t, s), as the paper's
    ``2x2x2x2``; arrays run ``(iv, iu, row, col)``, hence the swap.
    """
    parts = text.lower().replace(" ", "").split("x")
    try:
        u, v, t, s = (int(p) for p in parts)
    except ValueError as exc:
        raise ValueError(f"tile {text!r}: expected four integers UxVxTxS, e.g. 2x2x2x2") from exc
    if min(u, v, t, s) < 1:
        raise ValueError(f"tile {text!r}: every size must be >= 1")
    return (v, u, t, s)


def format_tile(tile: Tile) -> str:
    V, U, T, S = tile
    return f"{U}x{V}x{T}x{S}"


def sheared_grid(
    samples: NDArray[Any],
    tile: Tile,
    shift_row: NDArray[np.int64],
    shift_col: NDArray[np.int64],
) -> NDArray[Any]:
    """The padded tiled grid ``(NVt*V, NUt*U, NTt*T, NSt*S, C)`` of one slab's samples."""
    nv, nu, nt, ns, C = samples.shape
    V, U, T, S = tile
    NVt, NUt, NTt, NSt = tiled_grid_shape((nv, nu, nt, ns), tile, shift_row, shift_col)
    R, Cc = NTt * T, NSt * S
    if not shift_row.any() and not shift_col.any():
        return np.pad(
            np.asarray(samples),
            ((0, NVt * V - nv), (0, NUt * U - nu), (0, R - nt), (0, Cc - ns), (0, 0)),
            mode="edge",
        )
    grid = np.empty((NVt * V, NUt * U, R, Cc, C), dtype=samples.dtype)
    for iv in range(nv):
        sr = int(shift_row[iv])
        for iu in range(nu):
            sc = int(shift_col[iu])
            grid[iv, iu] = np.pad(
                np.asarray(samples[iv, iu]),
                ((sr, R - nt - sr), (sc, Cc - ns - sc), (0, 0)),
                mode="edge",
            )
    grid[nv:] = grid[nv - 1 : nv]
    grid[:, nu:] = grid[:, nu - 1 : nu]
    return grid


def grid_to_tiles(grid: NDArray[Any], tile: Tile) -> NDArray[Any]:
    """``(NVt*V, NUt*U, NTt*T, NSt*S, C)`` -> ``(NVt*NUt*NTt*NSt, V*U*T*S, C)``."""
    V, U, T, S = tile
    gv, gu, gt, gs, C = grid.shape
    x = grid.reshape(gv // V, V, gu // U, U, gt // T, T, gs // S, S, C)
    x = x.transpose(0, 2, 4, 6, 1, 3, 5, 7, 8)
    return np.ascontiguousarray(x).reshape(-1, V * U * T * S, C)


def tiles_to_grid(tiles: NDArray[Any], tile: Tile, grid_tiles: tuple[int, ...]) -> NDArray[Any]:
    """Inverse of :func:`grid_to_tiles` for a ``(NVt, NUt, NTt, NSt)`` grid of tiles."""
    V, U, T, S = tile
    NVt, NUt, NTt, NSt = grid_tiles
    C = tiles.shape[-1]
    x = tiles.reshape(NVt, NUt, NTt, NSt, V, U, T, S, C).transpose(0, 4, 1, 5, 2, 6, 3, 7, 8)
    return x.reshape(NVt * V, NUt * U, NTt * T, NSt * S, C)


def crop_grid(
    grid: NDArray[Any],
    slab_shape: tuple[int, int, int, int],
    shift_row: NDArray[np.int64],
    shift_col: NDArray[np.int64],
) -> NDArray[Any]:
    """The slab's samples back out of a tiled grid (inverse of :func:`sheared_grid`)."""
    nv, nu, nt, ns = slab_shape
    if not shift_row.any() and not shift_col.any():
        return grid[:nv, :nu, :nt, :ns]
    out = np.empty((nv, nu, nt, ns, grid.shape[-1]), dtype=grid.dtype)
    for iv in range(nv):
        sr = int(shift_row[iv])
        for iu in range(nu):
            sc = int(shift_col[iu])
            out[iv, iu] = grid[iv, iu, sr : sr + nt, sc : sc + ns]
    return out
