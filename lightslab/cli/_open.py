"""One opener for every command that reads a light field: a ``.lfz`` file or anything
:func:`~lightslab.lightfield.formats.load_lightfield` reads (store folder, lightpack
``.lid``, Stanford folder).

A ``.lfz`` is read in place: :func:`open_any` entropy-decodes it (the paper's stage 1) into a
:class:`~lightslab.lightfield.VQSource` that the renderer reads sample by sample (random
access, no full dequantisation); :func:`lfz_note` names the layout it is read in.
Where a command writes every sample (``export``, ``depth --out``), :func:`streaming_field`
wraps the source as a :class:`~lightslab.lightfield.LightField` whose sample arrays decode
one uv view (or one uv row) per index, so memory stays bounded by a row of views.
:func:`lfz_info` is ``lightslab info``'s view of a ``.lfz``: its settings, stages, layout
and the bytes of each kind of section.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from lightslab.compression import LFZ_MAGIC, header_bytes, read_lfz, read_lfz_sections
from lightslab.lightfield import LightField, VQSource
from lightslab.lightfield.formats import FormatError, load_lightfield
from lightslab.lightfield.sources import unpack_rgb

#: What every ``LF`` argument accepts, in words (help texts and error messages).
ACCEPTED = "a .lfz file, a store folder, a lightpack .lid or a Stanford folder"
LF_HELP = ("Light field: a .lfz file (read in place: random access, no full "
           "decompression), a store folder, a lightpack .lid or a Stanford folder.")

#: Samples fetched per batch when streaming views (bounds the coordinate arrays).
FETCH_CHUNK_SAMPLES = 1 << 20


def is_lfz(path: Path) -> bool:
    """True for a file named ``*.lfz`` or starting with the ``.lfz`` magic bytes."""
    if not path.is_file():
        return False
    if path.suffix.lower() == ".lfz":
        return True
    with path.open("rb") as f:
        return f.read(len(LFZ_MAGIC)) == LFZ_MAGIC


def open_lfz(path: Path) -> tuple[VQSource, Any]:
    """A ``.lfz`` file's source and header (:func:`lightslab.compression.read_lfz`'s);
    :class:`LfzError` (naming the file) for a truncated or corrupt one. The header rides on
    the source as ``lfz_header``."""
    source, header = read_lfz(path)
    object.__setattr__(source, "lfz_header", header)  # frozen dataclass, as read_lfz's depth
    return source, header


def open_any(path: Path, verify: bool = True, progress: bool = False) -> LightField | VQSource:
    """The light field at ``path``: a :class:`VQSource` for a ``.lfz`` (read in place), else
    a :class:`LightField` (``verify``: check a store's image checksums). Anything else
    raises :class:`FormatError` saying what is accepted."""
    if not path.exists():
        raise FormatError(f"{path}: no such light field ({ACCEPTED})")
    if is_lfz(path):
        return open_lfz(path)[0]
    if path.is_file() and path.suffix.lower() != ".lid":
        raise FormatError(f"{path}: not a light field ({ACCEPTED})")
    return load_lightfield(path, verify=verify, progress=progress)


def has_depth(lf: LightField | VQSource) -> bool:
    """True when at least one slab carries a depth channel (a store's or a ``.lfz``'s)."""
    depth = getattr(lf, "depth", None)
    return depth is not None and any(d is not None for d in depth)


def lfz_note(path: Path, source: VQSource) -> str:
    """One line: which ``.lfz`` layout a command reads ``path`` in."""
    settings = getattr(getattr(source, "lfz_header", None), "settings", None)
    mode = settings.get("mode", "?") if isinstance(settings, dict) else "?"
    return (f"{path}: .lfz read in place (mode {mode}, layout {source.fetch_layout}; "
            "random access, no full decompression)")


# -- streaming every sample -------------------------------------------------------------------
class SourceViews:
    """Slab ``k`` of a VQ source as a read-only ``(NV, NU, NT, NS, 3)`` uint8 array-like.

    ``a[iv, iu]`` decodes one view (NT, NS, 3) (rows top-first), ``a[iv]`` one uv row
    (NU, NT, NS, 3), through the source's random access (the same fetch the renderer
    reads); any other index, and ``np.asarray(a)``, decodes the whole slab first.
    """

    dtype = np.dtype(np.uint8)
    ndim = 5

    def __init__(self, source: VQSource, k: int) -> None:
        self.source = source
        self.k = k
        self.shape: tuple[int, int, int, int, int] = (*source.slabs[k].shape, 3)
        self._kvurc = np.zeros((0, 5), np.int64)
        self._packed = np.zeros(0, np.uint32)

    def _buffers(self, n_views: int) -> tuple[NDArray[np.int64], NDArray[np.uint32]]:
        """Coordinates ``(k, iv, iu, row, col)`` of ``n_views`` views, rows and columns
        filled once (only ``iv`` and ``iu`` change per batch), and the fetch output."""
        nt, ns = self.shape[2:4]
        n = n_views * nt * ns
        if self._kvurc.shape[0] != n:
            rows, cols = np.divmod(np.arange(nt * ns, dtype=np.int64), ns)
            self._kvurc = np.empty((n, 5), np.int64)
            self._kvurc[:, 0] = self.k
            self._kvurc[:, 3] = np.tile(rows, n_views)
            self._kvurc[:, 4] = np.tile(cols, n_views)
            self._packed = np.empty(n, np.uint32)
        return self._kvurc, self._packed

    def views(self, iv: int, ius: NDArray[np.int64]) -> NDArray[np.uint8]:
        """Views ``(iv, iu)`` for each ``iu`` in ``ius``: (len(ius), NT, NS, 3)."""
        nt, ns = self.shape[2:4]
        n = nt * ns
        out = np.empty((len(ius), nt, ns, 3), np.uint8)
        # batches of views, so the coordinates (40 bytes a sample) stay small
        step = min(len(ius), max(1, FETCH_CHUNK_SAMPLES // max(n, 1)))
        for i0 in range(0, len(ius), step):
            chunk = ius[i0 : i0 + step]
            kvurc, packed = self._buffers(step)
            kvurc, packed = kvurc[: len(chunk) * n], packed[: len(chunk) * n]
            kvurc[:, 1] = iv
            kvurc[:, 2] = np.repeat(chunk, n)
            self.source.fetch_many(kvurc, check=False, out=packed)  # in range by construction
            out[i0 : i0 + len(chunk)] = unpack_rgb(packed).reshape(len(chunk), nt, ns, 3)
        return out

    def _index(self, i: Any, n: int, axis: str) -> int:
        j = int(i)
        if not -n <= j < n:
            raise IndexError(f"{axis} {j} outside 0..{n - 1}")
        return j % n

    def __getitem__(self, key: Any) -> NDArray[np.uint8]:
        nv, nu = self.shape[:2]
        parts = key if isinstance(key, tuple) else (key,)
        ints = [isinstance(p, (int, np.integer)) for p in parts[:2]]
        if len(parts) == 1 and ints[0]:
            return self.views(self._index(parts[0], nv, "iv"), np.arange(nu, dtype=np.int64))
        if len(parts) >= 2 and all(ints):
            iv, iu = self._index(parts[0], nv, "iv"), self._index(parts[1], nu, "iu")
            view = self.views(iv, np.array([iu], np.int64))[0]
            return view[parts[2:]] if len(parts) > 2 else view
        return np.asarray(self)[key]

    def __array__(self, dtype: Any = None, copy: Any = None) -> NDArray[Any]:
        full = self.source.decode_slab(self.k)
        return full if dtype is None else full.astype(dtype)

    def __len__(self) -> int:
        return self.shape[0]


def streaming_field(source: VQSource, depth: Any = None) -> LightField:
    """``source`` as a :class:`LightField` whose samples decode per view or uv row on
    indexing (:class:`SourceViews`): what writers that go view by view read. ``depth``:
    the depth channel to carry (default: none)."""
    return LightField(list(source.slabs),
                      [SourceViews(source, k) for k in range(len(source.slabs))],
                      metadata=dict(source.metadata), background_rgb=source.background_rgb,
                      depth=depth)


# -- info -------------------------------------------------------------------------------------
def lfz_info(path: Path) -> tuple[dict[str, Any], VQSource]:
    """What ``info --json`` adds for a ``.lfz`` file (the common keys are
    :func:`lightslab.cli._formats.info_dict`'s), and the file's source.

    Keys: ``kind`` ``"lfz"``, ``container_version``, ``entropy``, ``settings`` (as written by
    ``compress``), ``stats`` (as recorded: ``psnr_db``, ``mse``, ...), ``psnr_db``,
    ``file_bytes`` (= ``disk_bytes``), ``ratio`` (uncompressed RGB bytes / file bytes),
    ``stages`` (per stage ``tile`` (V, U, T, S), ``n_codewords``, ``index_bytes``),
    ``prediction`` (None, or its blocks and reference counts), ``depth_slabs``, ``layout``
    (the random-access layout it is read in), ``header_bytes`` (preamble and JSON header),
    ``sections`` (per kind: ``count``, ``stored_bytes`` with framing, ``raw_bytes``) and
    ``verified`` (always True: reading checks every section's checksum).
    """
    source, header, sections = read_lfz_sections(path)
    object.__setattr__(source, "lfz_header", header)  # as open_lfz's
    size = path.stat().st_size
    n_samples = int(sum(math.prod(s.shape) for s in source.slabs))
    p = header.prediction
    depth = getattr(source, "depth", None) or []
    return {
        "kind": "lfz",
        "container_version": header.version,
        "entropy": header.entropy,
        "settings": dict(header.settings),
        "stats": dict(header.stats),
        "psnr_db": header.stats.get("psnr_db"),
        "file_bytes": size,
        "disk_bytes": size,
        "ratio": 3 * n_samples / size,
        "stages": [{"tile": list(st.tile), "n_codewords": st.n_codewords,
                    "index_bytes": st.index_bytes} for st in header.stages],
        "prediction": None if p is None else {
            "block_uv": p.block_uv, "block_st": p.block_st, "n_disp": p.n_disp,
            "phase_step": p.phase_step, "ref_codec": p.ref_codec,
            "n_refs": [len(r) for r in p.ref_uv]},
        "depth_slabs": [k for k, d in enumerate(depth) if d is not None],
        "layout": source.fetch_layout,
        "header_bytes": header_bytes(path),
        "sections": sections,
        "verified": True,
    }, source
