"""Uncompressed samples in the renderer's form: :class:`RawSource` and its fetch."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numba as nb
import numpy as np
from numpy.typing import NDArray

from .._lightfield import LightField
from .._slab import LightSlab
from ._dispatch import SampleSource
from ._lanes import spread_rgb

_NUMBA_DEPS: tuple[str, ...] = ()  # fetch_raw inlines nothing from other modules

TILE = 4  # st tile edge: a 4 x 4 tile of packed RGB is one 64-byte cache line


@nb.njit(inline="always", cache=True)
def fetch_raw(src: tuple[Any, ...], k: int, iv: int, iu: int, row: int, col: int) -> np.uint64:
    buf, meta = src
    off = meta[k, 0]
    nu = meta[k, 1]
    image_stride = meta[k, 5]
    tiles_per_row = meta[k, 6]
    tile = (row >> 2) * tiles_per_row + (col >> 2)
    # Unsigned index: skips numba's negative-index wraparound on the hot path.
    return buf[np.uintp(off + (iv * nu + iu) * image_stride + (tile << 4) + ((row & 3) << 2) + (col & 3))]


def tile_images(packed: NDArray[np.unsignedinteger]) -> NDArray[np.unsignedinteger]:
    """(NV, NU, NT, NS) packed -> flat, each st image as 4 x 4 tiles (edge-padded)."""
    nv, nu, nt, ns = packed.shape
    nt4, ns4 = -(-nt // TILE), -(-ns // TILE)
    if (nt4 * TILE, ns4 * TILE) != (nt, ns):
        packed = np.pad(packed, ((0, 0), (0, 0), (0, nt4 * TILE - nt), (0, ns4 * TILE - ns)), mode="edge")
    tiles = packed.reshape(nv, nu, nt4, TILE, ns4, TILE).transpose(0, 1, 2, 4, 3, 5)
    return np.ascontiguousarray(tiles).reshape(-1)


@dataclass(frozen=True)
class RawSource:
    """Uncompressed samples of every slab in one flat buffer of RGB lanes (uint64,
    ``r | g << 16 | b << 32``: 8 bytes a sample, so the kernels blend three channels with
    one multiply per sample).

    ``meta[k] = (offset, NU, NV, NT, NS, image_stride, tiles_per_row)`` (int64). Each st
    image is stored as 4 x 4 tiles (one cache line each, edges padded), so a bilinear st
    footprint usually touches one or two lines instead of two or more.
    """

    slabs: list[LightSlab]
    background_rgb: tuple[int, int, int]
    buf: NDArray[np.uint64]
    meta: NDArray[np.int64]
    numba_fetch_lanes: bool = True

    @property
    def numba_fetch(self) -> Any:
        return fetch_raw

    @property
    def numba_src(self) -> tuple[Any, ...]:
        return (self.buf, self.meta)

    @classmethod
    def from_lightfield(cls, lf: LightField) -> RawSource:
        parts = []
        meta = np.zeros((len(lf.slabs), 7), dtype=np.int64)
        off = 0
        for k, slab in enumerate(lf.slabs):
            arr = lf.sample_array(k)
            if arr.shape[-1] < 3:
                arr = np.repeat(arr[..., :1], 3, axis=-1)
            flat = tile_images(spread_rgb(arr[..., :3]))
            nv, nu, nt, ns = slab.shape
            ns4, nt4 = -(-ns // TILE), -(-nt // TILE)
            meta[k] = (off, nu, nv, nt, ns, nt4 * ns4 * TILE * TILE, ns4)
            parts.append(flat)
            off += flat.size
        buf = np.concatenate(parts) if parts else np.zeros(0, np.uint64)
        return cls(list(lf.slabs), tuple(lf.background_rgb), buf, meta)  # type: ignore[arg-type]


def as_source(obj: LightField | SampleSource) -> SampleSource:
    """A :class:`SampleSource` for a light field (packed once) or a source as it is."""
    if isinstance(obj, LightField):
        cached = obj.__dict__.get("_raw_source")
        if cached is None:
            cached = RawSource.from_lightfield(obj)
            obj.__dict__["_raw_source"] = cached
        return cached
    return obj
