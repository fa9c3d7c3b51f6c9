"""What the renderer reads samples from, and the kind dispatch that keeps compiled loops in
numba's disk cache.

A source gives the renderer's compiled kernel one function and its data:
``fetch(src, k, iv, iu, row, col)``, the RGB of one sample of slab ``k`` with integer
indices already clamped to the slab's grid (``0 <= iv < NV`` etc.), either packed as
``np.uint32`` ``r | g << 8 | b << 16`` or, when the source's ``numba_fetch_lanes`` is True,
as ``np.uint64`` 16-bit lanes ``r | g << 16 | b << 32`` (what the kernels blend in; a
packed fetch is spread on the fly). ``fetch`` is an ``@numba.njit(inline="always")`` function
and ``src`` a tuple of numpy arrays, so the kernel is specialised and inlined per source kind.

Compiled loops do not take ``fetch`` itself as an argument (a dispatcher's numba type differs
in every process, which defeats ``cache=True``). They take :func:`tagged_src` and call
:func:`fetch_tagged`: the kind travels as the field name of a one-element record array, and
an overload picks the registered fetch at compile time.
"""

from __future__ import annotations

import functools
import hashlib
import sys
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import numpy as np
from numba.extending import overload

from .._slab import LightSlab
from . import _lanes
from ._lanes import spread_packed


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


class FetchSource(Protocol):
    """The part of a :class:`SampleSource` compiled loops need: a fetch and its data."""

    @property
    def numba_fetch(self) -> Any: ...

    @property
    def numba_src(self) -> tuple[Any, ...]: ...


_FETCHERS: dict[str, Any] = {}


@functools.cache
def module_digest(*module_names: str) -> str:
    """Hash of the modules' sources, their ``_NUMBA_DEPS`` (the helper modules their
    kernels inline), this module and the lane helpers. Numba's cache only watches a
    kernel's own file, so this digest is folded into a kernel's argument types instead: an
    edit to any module a kernel inlines then compiles afresh rather than reusing a stale
    kernel."""
    names: list[str] = []
    for name in module_names:
        for dep in (name, *getattr(sys.modules[name], "_NUMBA_DEPS", ())):
            if dep not in names:
                names.append(dep)
    text = b""
    for name in (*names, __name__, _lanes.__name__):
        f = getattr(sys.modules[name], "__file__", None)
        text += Path(f).read_bytes() if f else b""
    return hashlib.sha1(text).hexdigest()[:12]


def kernel_stamp(*module_names: str) -> np.ndarray:
    """A one-element record array whose field name is :func:`module_digest` of the modules:
    passed (unused) to a cached kernel that inlines helpers from those modules, so that an
    edit to them selects a fresh compile instead of a stale cache entry."""
    return np.zeros(1, dtype=np.dtype([(f"deps@{module_digest(*module_names)}", np.int64)]))


def fetch_tag(fetch: Any) -> str:
    module = fetch.py_func.__module__
    return f"{module}.{fetch.py_func.__qualname__}@{module_digest(module)}"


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
