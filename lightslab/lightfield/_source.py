"""Sample sources: what the renderer reads samples from, raw or compressed.

A source gives the renderer's compiled kernel one function and its data:
``fetch(src, k, iv, iu, row, col)``, the RGB of one sample of slab ``k`` with integer
indices already clamped to the slab's grid (``0 <= iv < NV`` etc.), either packed as
``np.uint32`` ``r | g << 8 | b << 16`` or, when the source's ``numba_fetch_lanes`` is True,
as ``np.uint64`` 16-bit lanes ``r | g << 16 | b << 32`` (what the kernels blend in; a
packed fetch is spread on the fly). ``fetch`` is an ``@numba.njit(inline="always")`` function and
``src`` a tuple of numpy arrays, so the kernel is specialised and inlined per source kind.
A compressed source (vector-quantised tiles) supplies its own ``fetch``: O(1) random access,
no full decompression.
"""

from __future__ import annotations

import functools
import hashlib
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import numba as nb
import numpy as np
from numba.extending import overload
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


TILE = 4  # st tile edge: a 4 x 4 tile of packed RGB is one 64-byte cache line


def spread_rgb(img: NDArray[np.uint8]) -> NDArray[np.uint64]:
    """(..., 3) uint8 -> (...) uint64 lanes ``r | g << 16 | b << 32``."""
    a = np.ascontiguousarray(img)
    out = a[..., 0].astype(np.uint64)
    out |= a[..., 1].astype(np.uint64) << np.uint64(16)
    out |= a[..., 2].astype(np.uint64) << np.uint64(32)
    return out


@nb.njit(inline="always", cache=True)
def spread_packed(p: np.uint32) -> np.uint64:
    """Packed ``r | g << 8 | b << 16`` -> lanes ``r | g << 16 | b << 32``."""
    q = np.uint64(p)
    return (
        (q & np.uint64(0xFF))
        | ((q & np.uint64(0xFF00)) << np.uint64(8))
        | ((q & np.uint64(0xFF0000)) << np.uint64(16))
    )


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


# -- kind dispatch that survives numba's on-disk cache ---------------------------------------
# Passing ``fetch`` itself as a kernel argument defeats ``cache=True`` (a dispatcher's type
# differs in every process). Instead the kind is a record field name in a one-element header
# array, ``(header, *src)``; an overload picks the registered fetch at compile time.
_FETCHERS: dict[str, Any] = {}


@functools.cache
def _module_digest(module_name: str) -> str:
    """Hash of a module's source: numba's cache only watches the kernel's own file, so the
    fetch's module (and this one) are folded into the kernel's argument types instead; an
    edit to either then compiles afresh rather than reusing a stale kernel."""
    module = sys.modules[module_name]
    text = b""
    # the fetch module names the helper modules its fetches call in ``_NUMBA_DEPS``
    for name in (module_name, *getattr(module, "_NUMBA_DEPS", ())):
        f = getattr(sys.modules[name], "__file__", None)
        text += Path(f).read_bytes() if f else b""
    return hashlib.sha1(text + Path(__file__).read_bytes()).hexdigest()[:12]


def fetch_tag(fetch: Any) -> str:
    module = fetch.py_func.__module__
    return f"{module}.{fetch.py_func.__qualname__}@{_module_digest(module)}"


class FetchSource(Protocol):
    """The part of a :class:`SampleSource` compiled loops need: a fetch and its data."""

    @property
    def numba_fetch(self) -> Any: ...

    @property
    def numba_src(self) -> tuple[Any, ...]: ...


def tagged_src(source: FetchSource) -> tuple[Any, ...]:
    """``(header, *source.numba_src)`` for kernels that call :func:`fetch_tagged` (flat:
    parallel kernels take tuples of arrays, not nested tuples)."""
    fetch = source.numba_fetch
    lanes = bool(getattr(source, "numba_fetch_lanes", False))
    tag = fetch_tag(fetch) + ("|lanes" if lanes else "|packed")
    _FETCHERS[tag] = fetch
    header = np.zeros(1, dtype=np.dtype([(tag, np.int64)], align=True))
    return (header, *source.numba_src)


def fetch_tagged(src: tuple[Any, ...], k: int, iv: int, iu: int, row: int, col: int) -> np.uint64:
    """A sample as uint64 lanes ``r | g << 16 | b << 32``. Python-level fallback; in
    compiled code the overload below is used."""
    tag = src[0].dtype.names[0]
    value = _FETCHERS[tag].py_func(src[1:], k, iv, iu, row, col)
    return value if tag.endswith("|lanes") else spread_packed.py_func(value)


@overload(fetch_tagged, inline="always")
def _fetch_tagged_impl(src, k, iv, iu, row, col):  # type: ignore[no-untyped-def]
    tag = next(iter(src.types[0].dtype.fields))
    fn = _FETCHERS[tag]
    if tag.endswith("|lanes"):

        def impl(src, k, iv, iu, row, col):  # type: ignore[no-untyped-def]
            return fn(src[1:], k, iv, iu, row, col)

        return impl

    def impl_packed(src, k, iv, iu, row, col):  # type: ignore[no-untyped-def]
        return spread_packed(fn(src[1:], k, iv, iu, row, col))

    return impl_packed
