"""Sample sources: what the renderer reads samples from, raw or compressed.

A source gives the renderer's compiled kernel one function and its data:
``fetch(src, k, iv, iu, row, col) -> np.uint32``, the RGB of one sample of slab ``k``
packed as ``r | g << 8 | b << 16``, with integer indices already clamped to the slab's
grid (``0 <= iv < NV`` etc.). ``fetch`` is an ``@numba.njit(inline="always")`` function and
``src`` a tuple of numpy arrays, so the kernel is specialised and inlined per source kind.
A compressed source (vector-quantised tiles) supplies its own ``fetch``: O(1) random access,
no full decompression.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import numba as nb
import numpy as np
from numpy.typing import NDArray

from ._lightfield import LightField
from ._slab import LightSlab


@runtime_checkable
class SampleSource(Protocol):
    @property
    def slabs(self) -> list[LightSlab]: ...

    @property
    def background_rgb(self) -> tuple[int, int, int]: ...

    @property
    def numba_fetch(self) -> Any: ...

    @property
    def numba_src(self) -> tuple[Any, ...]: ...


def pack_rgb(img: NDArray[np.uint8]) -> NDArray[np.uint32]:
    """(..., 3) uint8 -> (...) uint32 ``r | g << 8 | b << 16``."""
    a = np.ascontiguousarray(img)
    out = a[..., 0].astype(np.uint32)
    out |= a[..., 1].astype(np.uint32) << 8
    out |= a[..., 2].astype(np.uint32) << 16
    return out


def unpack_rgb(packed: NDArray[np.uint32]) -> NDArray[np.uint8]:
    p = np.asarray(packed, dtype=np.uint32)
    return np.stack([(p >> s) & 0xFF for s in (0, 8, 16)], axis=-1).astype(np.uint8)


@nb.njit(inline="always", cache=True)
def fetch_raw(src: tuple[Any, ...], k: int, iv: int, iu: int, row: int, col: int) -> np.uint32:
    buf, meta = src
    off = meta[k, 0]
    nu = meta[k, 1]
    nt = meta[k, 3]
    ns = meta[k, 4]
    # Unsigned index: skips numba's negative-index wraparound on the hot path.
    return buf[np.uintp(off + ((iv * nu + iu) * nt + row) * ns + col)]


@dataclass(frozen=True)
class RawSource:
    """Uncompressed samples of every slab in one flat packed-RGB buffer.

    ``meta[k] = (offset, NU, NV, NT, NS)`` (int64); sample ``(k, iv, iu, row, col)`` is
    ``buf[offset + ((iv * NU + iu) * NT + row) * NS + col]``.
    """

    slabs: list[LightSlab]
    background_rgb: tuple[int, int, int]
    buf: NDArray[np.uint32]
    meta: NDArray[np.int64]

    @property
    def numba_fetch(self) -> Any:
        return fetch_raw

    @property
    def numba_src(self) -> tuple[Any, ...]:
        return (self.buf, self.meta)

    @classmethod
    def from_lightfield(cls, lf: LightField) -> RawSource:
        sizes = [int(np.prod(s.shape)) for s in lf.slabs]
        buf = np.empty(sum(sizes), dtype=np.uint32)
        meta = np.zeros((len(lf.slabs), 5), dtype=np.int64)
        off = 0
        for k, (slab, n) in enumerate(zip(lf.slabs, sizes, strict=True)):
            arr = lf.sample_array(k)
            if arr.shape[-1] < 3:
                arr = np.repeat(arr[..., :1], 3, axis=-1)
            buf[off : off + n] = pack_rgb(arr[..., :3]).reshape(-1)
            nv, nu, nt, ns = slab.shape
            meta[k] = (off, nu, nv, nt, ns)
            off += n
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
