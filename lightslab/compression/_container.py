"""The ``.lfz`` container: one file, every section checksummed.

Layout (little-endian)::

    magic   b"LFZ\\x1a"                4 bytes
    version u16                         CONTAINER_VERSION
    flags   u16                         0
    hlen    u32                         header length
    hcrc    u32                         crc32 of the header bytes
    header  hlen bytes                  UTF-8 JSON, see :class:`Header`
    sections, in the header's order, each:
        clen u64  (compressed length)   rlen u64 (raw length)
        ccrc u32  (crc32 of the stored bytes)  rcrc u32 (crc32 of the raw bytes)
        payload  clen bytes             entropy-coded (zstd or gzip) raw bytes
    trailer b"LFZE" + u64 total file length

Sections: per stage its codebook (``(K, n, 3)`` decoded sample values: uint8 when they all
lie in 0..255, as the paper's 8-bit elements, else int16 as two byte planes, high bytes
first), then per stage and slab the index array (uint8 when K <= 256, else uint16
little-endian: the paper's padding of log2 K bits to whole bytes), its axes stored in the
header's ``index_order`` (optionally as byte planes). Predictive files (``header.prediction``)
then hold, per slab, each reference view's WebP bytes and the slab's prediction entries
(uint16 as two byte planes); every decoded reference must match the crc32 the encoder
recorded, so a decoder that would predict differently is refused. Every section is
entropy-coded alone.
Loading is the paper's stage 1 (entropy decoding); anything truncated, bit-flipped or
inconsistent raises :class:`LfzError` naming the file and section.
Files with a depth channel (version 4, ``header.depth``) end with one section per slab
with depth and uv view (:mod:`._depthcodec`: 16-bit disparity, 8-bit confidence, zstd), so
any view's depth decodes alone.
"""

from __future__ import annotations

import gzip
import json
import lzma
import struct
import zlib
from pathlib import Path
from typing import Any, Literal

import numpy as np
import zstandard
from numpy.typing import NDArray
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from lightslab.lightfield import GeometryError, LightSlab, LightslabError, SlabDepth
from lightslab.lightfield.sources import (
    ViewPrediction,
    VQSource,
    VQStage,
    block_grid_shape,
    tiled_grid_shape,
)

from ._depthcodec import DEPTH_CODEC, MIN_STEP, DepthHeader, decode_slab, encode_slab
from ._predict import RefCodecError, decode_ref, ref_crc

MAGIC = b"LFZ\x1a"
TRAILER = b"LFZE"
CONTAINER_VERSION = 3
# version 2 added the optional prediction sections, 3 the prediction's phase_step, 4 the
# optional depth sections (written only by files that carry depth: others stay version 3)
DEPTH_CONTAINER_VERSION = 4
READ_VERSIONS = (1, 2, 3, 4)
_PRE = struct.Struct("<4sHHII")
_SEC = struct.Struct("<QQII")
_END = struct.Struct("<4sQ")
MAX_HEADER = 64 << 20


class LfzError(LightslabError, ValueError):
    """A ``.lfz`` file that cannot be read safely (corrupt, truncated, unsupported)."""


class StageHeader(BaseModel):
    model_config = ConfigDict(extra="forbid")
    tile: list[int] = Field(min_length=4, max_length=4)
    n_codewords: int = Field(ge=1, le=65536)
    index_bytes: Literal[1, 2]
    byte_planes: bool
    codebook_dtype: Literal["u1", "<i2"]
    index_order: list[int] = Field(min_length=4, max_length=4)
    shift_row: list[list[int]]
    shift_col: list[list[int]]


class PredictionHeader(BaseModel):
    model_config = ConfigDict(extra="forbid")
    block_uv: int = Field(ge=1, le=1 << 15)
    block_st: int = Field(ge=1, le=1 << 15)
    n_disp: int = Field(ge=1, le=256)
    phase_step: Literal[1, 2, 4] = 1
    ref_codec: Literal["webp"]
    ref_uv: list[list[list[int]]]  # per slab, per reference: (iv, iu)
    ref_bytes: list[list[int]]  # per slab, per reference: WebP length
    ref_crc: list[list[int]]  # per slab, per reference: crc32 of the decoded RGB bytes


class Header(BaseModel):
    model_config = ConfigDict(extra="forbid")
    format: Literal["lightslab-lfz"]
    version: int
    entropy: Literal["zstd", "gzip", "xz", "ppmd"]
    slabs: list[dict[str, Any]] = Field(min_length=1)
    background_rgb: list[int] = Field(min_length=3, max_length=3)
    stages: list[StageHeader] = Field(min_length=1, max_length=8)
    settings: dict[str, Any]
    metadata: dict[str, Any]
    stats: dict[str, Any] = Field(default_factory=dict)
    prediction: PredictionHeader | None = None
    depth: DepthHeader | None = None


def index_bytes(n_codewords: int) -> int:
    """Bytes per index: ``ceil(log2 K / 8)``, at least 1 (the paper pads 14 bits to 2)."""
    bits = max(1, int(np.ceil(np.log2(max(2, n_codewords)))))
    return (bits + 7) // 8


# PPMd (context modelling, symmetric): each section tries these model orders and keeps the
# smallest, recorded in the payload's first byte; the model memory is fixed.
PPMD_ORDERS = (2, 3, 4)
PPMD_MEM = 16 << 20


def _compress(raw: bytes, entropy: str, level: int) -> bytes:
    if entropy == "zstd":
        return zstandard.ZstdCompressor(level=level).compress(raw)
    if entropy == "xz":
        return lzma.compress(raw, format=lzma.FORMAT_XZ, preset=9 | lzma.PRESET_EXTREME)
    if entropy == "ppmd":
        import pyppmd

        coded = [(pyppmd.compress(raw, max_order=o, mem_size=PPMD_MEM), o) for o in PPMD_ORDERS]
        data, order = min(coded, key=lambda c: (len(c[0]), c[1]))  # the shortest, then lowest order
        return bytes([order]) + data
    return gzip.compress(raw, compresslevel=min(9, max(1, level)), mtime=0)


def _decompress(data: bytes, entropy: str, rlen: int) -> bytes:
    if entropy == "zstd":
        return zstandard.ZstdDecompressor().decompress(data, max_output_size=rlen)
    if entropy == "xz":
        return lzma.LZMADecompressor(format=lzma.FORMAT_XZ).decompress(data, max_length=rlen)
    if entropy == "ppmd":
        import pyppmd

        if not data or data[0] not in PPMD_ORDERS:
            raise ValueError("unknown PPMd model order")
        # stored bytes are crc-checked before this, so the end mark is the encoder's
        out = pyppmd.decompress(data[1:], max_order=data[0], mem_size=PPMD_MEM)
        if not isinstance(out, bytes):
            raise ValueError("PPMd returned text")
        return out
    return gzip.decompress(data)


def _index_raw(idx: NDArray[Any], nbytes: int, planes: bool) -> bytes:
    a = np.ascontiguousarray(idx, dtype="<u2" if nbytes == 2 else "u1").ravel()
    if nbytes == 2 and planes:
        b = a.view(np.uint8).reshape(-1, 2)
        return b[:, 1].tobytes() + b[:, 0].tobytes()
    return a.tobytes()


def _index_from_raw(raw: bytes, nbytes: int, planes: bool, shape: tuple[int, ...]) -> Any:
    n = int(np.prod(shape))
    if nbytes == 1:
        return np.frombuffer(raw, np.uint8).astype(np.uint16).reshape(shape)
    if planes:
        b = np.frombuffer(raw, np.uint8)
        hi, lo = b[:n].astype(np.uint16), b[n:].astype(np.uint16)
        return ((hi << 8) | lo).reshape(shape)
    return np.frombuffer(raw, "<u2").astype(np.uint16).reshape(shape)


def _codebook_raw(cb: NDArray[Any], dtype: str) -> bytes:
    if dtype == "u1":
        return np.ascontiguousarray(cb, dtype=np.uint8).tobytes()
    a = np.ascontiguousarray(cb, dtype="<i2").ravel().view(np.uint8).reshape(-1, 2)
    return a[:, 1].tobytes() + a[:, 0].tobytes()  # byte planes: high bytes are near-constant


def _codebook_from_raw(raw: bytes, dtype: str, n: int) -> NDArray[np.int16]:
    if dtype == "u1":
        return np.frombuffer(raw, np.uint8).astype(np.int16).reshape(-1, n, 3)
    b = np.frombuffer(raw, np.uint8)
    half = b.size // 2
    v = (b[:half].astype(np.uint16) << 8) | b[half:].astype(np.uint16)
    return v.view(np.int16).reshape(-1, n, 3).copy()


def save_lfz(source: VQSource, path: str | Path, settings: dict[str, Any],
             entropy: str = "zstd", level: int = 19, byte_planes: bool = False,
             index_order: tuple[int, int, int, int] = (0, 1, 2, 3),
             stats: dict[str, Any] | None = None,
             ref_blobs: list[list[bytes]] | None = None,
             depth: list[SlabDepth | None] | None = None) -> int:
    """Write ``source`` as one ``.lfz`` file; returns its size in bytes.

    ``index_order``: the order in which the index grid's axes ``(v, u, t, s)`` are stored
    (outermost first); ``(2, 0, 3, 1)`` (tile row, v, tile column, u) puts the tiles that
    see the same scene point from neighbouring views next to each other, which the entropy
    coder exploits. The loaded arrays are the same whatever the order.

    A predictive ``source`` needs ``ref_blobs``: per slab, the WebP bytes its reference
    images were decoded from. ``depth`` (one entry per slab, None where a slab has none)
    adds the depth sections (:mod:`._depthcodec`) and makes the file version 4.
    """
    if sorted(index_order) != [0, 1, 2, 3]:
        raise ValueError(f"index_order {index_order} is not a permutation of (0, 1, 2, 3)")
    stages = []
    sections: list[bytes] = []
    for j, st in enumerate(source.stages):
        nb = index_bytes(st.n_codewords)
        small = bool(st.codebook.min(initial=0) >= 0 and st.codebook.max(initial=0) <= 255)
        stages.append(StageHeader(
            tile=list(st.tile), n_codewords=st.n_codewords, index_bytes=nb,  # type: ignore[arg-type]
            byte_planes=byte_planes and nb == 2,
            codebook_dtype="u1" if small else "<i2", index_order=list(index_order),
            shift_row=[source.shifts(j, k)[0].tolist() for k in range(len(source.slabs))],
            shift_col=[source.shifts(j, k)[1].tolist() for k in range(len(source.slabs))],
        ))
        sections.append(_codebook_raw(st.codebook, stages[-1].codebook_dtype))
    for j, st in enumerate(source.stages):
        for k in range(len(source.slabs)):
            sections.append(_index_raw(np.transpose(st.indices[k], index_order),
                                       stages[j].index_bytes, stages[j].byte_planes))
    pred_header = None
    pv = source.prediction
    if pv is not None:
        if ref_blobs is None or [len(b) for b in ref_blobs] != [len(r) for r in pv.refs]:
            raise ValueError("a predictive source needs the WebP bytes of every reference")
        for k in range(len(source.slabs)):
            for i, blob in enumerate(ref_blobs[k]):
                if decode_ref(blob, pv.refs[k].shape[1:3]).tobytes() != pv.refs[k][i].tobytes():
                    raise ValueError(f"slab {k} reference {i}: WebP bytes do not decode to it")
                sections.append(blob)
            e = np.ascontiguousarray(pv.entries[k], dtype="<u2").ravel().view(np.uint8)
            sections.append(e[1::2].tobytes() + e[0::2].tobytes())
        pred_header = PredictionHeader(
            block_uv=pv.block_uv, block_st=pv.block_st, n_disp=pv.n_disp,
            phase_step=pv.phase_step, ref_codec="webp",  # type: ignore[arg-type]
            ref_uv=[u.tolist() for u in pv.ref_uv],
            ref_bytes=[[len(b) for b in bl] for bl in ref_blobs],
            ref_crc=[[ref_crc(r) for r in refs] for refs in pv.refs],
        )
    depth_header, depth_sections = _depth_sections(source.slabs, depth)
    version = DEPTH_CONTAINER_VERSION if depth_header is not None else CONTAINER_VERSION
    header = Header(
        format="lightslab-lfz", version=version, entropy=entropy,  # type: ignore[arg-type]
        slabs=[s.to_dict() for s in source.slabs],
        background_rgb=[int(c) for c in source.background_rgb],
        stages=stages, settings=settings, metadata=dict(source.metadata),
        stats=dict(stats or {}), prediction=pred_header, depth=depth_header,
    )
    # without depth the header keeps its version 3 bytes (old readers refuse unknown keys)
    hbytes = header.model_dump_json(exclude={"depth"} if depth_header is None else None).encode()
    out = bytearray(_PRE.pack(MAGIC, version, 0, len(hbytes), zlib.crc32(hbytes)))
    out += hbytes
    coded = [(raw, entropy) for raw in sections] + [(raw, "zstd") for raw in depth_sections]
    for raw, coder in coded:
        comp = _compress(raw, coder, level if coder == entropy else 9)
        out += _SEC.pack(len(comp), len(raw), zlib.crc32(comp), zlib.crc32(raw))
        out += comp
    out += _END.pack(TRAILER, len(out) + _END.size)
    Path(path).write_bytes(bytes(out))
    return len(out)


def parse_header(data: bytes, name: str = "<bytes>") -> tuple[Header, int]:
    """Validate the preamble and header; returns the header and the offset after it."""
    if len(data) < _PRE.size:
        raise LfzError(f"{name}: truncated: {len(data)} bytes, not a .lfz file")
    magic, version, flags, hlen, hcrc = _PRE.unpack_from(data, 0)
    if magic != MAGIC:
        raise LfzError(f"{name}: not a .lfz file (bad magic {magic!r})")
    if flags != 0:
        raise LfzError(f"{name}: unknown flags {flags:#x} (file corrupt or newer)")
    if version not in READ_VERSIONS:
        raise LfzError(f"{name}: .lfz version {version} unsupported (this reads "
                       f"{', '.join(map(str, READ_VERSIONS))})")
    if hlen > MAX_HEADER or _PRE.size + hlen > len(data):
        raise LfzError(f"{name}: truncated header ({hlen} bytes declared)")
    hbytes = data[_PRE.size : _PRE.size + hlen]
    if zlib.crc32(hbytes) != hcrc:
        raise LfzError(f"{name}: header checksum mismatch (file corrupt)")
    try:
        header = Header.model_validate(json.loads(hbytes.decode("utf-8")))
    except (ValueError, ValidationError) as exc:  # JSON, UTF-8 and schema errors
        raise LfzError(f"{name}: invalid header: {str(exc).splitlines()[0]}") from exc
    if header.version != version:
        raise LfzError(f"{name}: header version {header.version} != preamble {version}")
    p = header.prediction
    if p is not None:
        n = len(header.slabs)
        if version < 2 or not len(p.ref_uv) == len(p.ref_bytes) == len(p.ref_crc) == n:
            raise LfzError(f"{name}: prediction tables for the wrong number of slabs")
        if version < 3 and p.phase_step != 1:
            raise LfzError(f"{name}: phase_step in a version {version} file")
        for k in range(n):
            if not 1 <= len(p.ref_uv[k]) == len(p.ref_bytes[k]) == len(p.ref_crc[k]) <= 256 or any(
                    len(uv) != 2 for uv in p.ref_uv[k]):
                raise LfzError(f"{name}: slab {k}: inconsistent reference tables")
    for j, st in enumerate(header.stages):
        if min(st.tile) < 1 or int(np.prod(st.tile)) > 65535:
            raise LfzError(f"{name}: stage {j}: invalid tile {st.tile}")
        if st.index_bytes != index_bytes(st.n_codewords):
            raise LfzError(f"{name}: stage {j}: {st.index_bytes}-byte indices for "
                           f"{st.n_codewords} codewords")
        if sorted(st.index_order) != [0, 1, 2, 3]:
            raise LfzError(f"{name}: stage {j}: index_order {st.index_order} invalid")
        if len(st.shift_row) != len(header.slabs) or len(st.shift_col) != len(header.slabs):
            raise LfzError(f"{name}: stage {j}: shift tables for the wrong number of slabs")
    return header, _PRE.size + hlen


def _slabs(header: Header, name: str) -> list[LightSlab]:
    out = []
    for k, d in enumerate(header.slabs):
        try:
            out.append(LightSlab.from_dict(d))
        except (ValueError, KeyError, TypeError, IndexError) as exc:
            raise LfzError(f"{name}: slab {k} geometry invalid: {exc}") from exc
    return out


#: The kind of each section label :func:`read_lfz` reads, for :func:`read_lfz_sections`.
SECTION_KINDS = {"codebook": "codebooks", "indices": "indices", "reference": "reference views",
                 "prediction": "prediction entries", "depth": "depth"}


def read_lfz_sections(path: str | Path) -> tuple[VQSource, Header, list[dict[str, Any]]]:
    """:func:`read_lfz`, plus the bytes per kind of section, in file order of first
    appearance: ``section`` (one of :data:`SECTION_KINDS`' values), ``count``,
    ``stored_bytes`` (entropy coded, with the 24-byte framing) and ``raw_bytes``."""
    source, header, read = _read(Path(path))
    rows: dict[str, dict[str, Any]] = {}
    for label, stored, raw in read:
        kind = SECTION_KINDS[label.split()[0]]
        row = rows.setdefault(kind, {"section": kind, "count": 0, "stored_bytes": 0,
                                     "raw_bytes": 0})
        row["count"] += 1
        row["stored_bytes"] += stored
        row["raw_bytes"] += raw
    return source, header, list(rows.values())


def header_bytes(path: str | Path) -> int:
    """Bytes of a ``.lfz`` file's preamble and JSON header (where its sections start), read
    from the preamble alone; :class:`LfzError` where there is none."""
    with Path(path).open("rb") as f:
        pre = f.read(_PRE.size)
    if len(pre) < _PRE.size or pre[:len(MAGIC)] != MAGIC:
        raise LfzError(f"{path}: not a .lfz file")
    return _PRE.size + int(_PRE.unpack_from(pre, 0)[3])


def read_lfz(path: str | Path) -> tuple[VQSource, Header]:
    """Load (entropy-decode) a ``.lfz`` file into a :class:`VQSource` ready for rendering."""
    source, header, _ = _read(Path(path))
    return source, header


def _read(p: Path) -> tuple[VQSource, Header, list[tuple[str, int, int]]]:
    """:func:`read_lfz`, also listing each section as (label, stored bytes, raw bytes)."""
    name = str(p)
    data = p.read_bytes()
    header, pos = parse_header(data, name)
    if len(data) < pos + _END.size:
        raise LfzError(f"{name}: truncated (no sections)")
    tag, total = _END.unpack_from(data, len(data) - _END.size)
    if tag != TRAILER or total != len(data):
        raise LfzError(f"{name}: truncated or extended (trailer says {total} bytes, "
                       f"file has {len(data)})")
    slabs = _slabs(header, name)
    end = len(data) - _END.size
    read: list[tuple[str, int, int]] = []

    def section(label: str, want: int, entropy: str | None = None) -> bytes:
        nonlocal pos
        if pos + _SEC.size > end:
            raise LfzError(f"{name}: truncated in section {label}")
        clen, rlen, ccrc, rcrc = _SEC.unpack_from(data, pos)
        pos += _SEC.size
        if rlen != want or pos + clen > end:
            raise LfzError(f"{name}: section {label} has {rlen} raw bytes, expected {want}"
                           if rlen != want else f"{name}: truncated in section {label}")
        comp = data[pos : pos + clen]
        pos += clen
        read.append((label, _SEC.size + clen, rlen))
        if zlib.crc32(comp) != ccrc:
            raise LfzError(f"{name}: checksum mismatch in section {label} (file corrupt)")
        try:
            raw = _decompress(comp, entropy or header.entropy, rlen)
        except Exception as exc:  # any decoder failure on checksummed data is corruption
            raise LfzError(f"{name}: section {label} does not decode: {exc}") from exc
        if len(raw) != rlen or zlib.crc32(raw) != rcrc:
            raise LfzError(f"{name}: decoded section {label} fails its checksum")
        return raw

    codebooks = []
    for j, st in enumerate(header.stages):
        n = int(np.prod(st.tile))
        isz = 1 if st.codebook_dtype == "u1" else 2
        raw = section(f"codebook {j}", st.n_codewords * n * 3 * isz)
        codebooks.append(_codebook_from_raw(raw, st.codebook_dtype, n))
    stages = []
    for j, st in enumerate(header.stages):
        tile = (st.tile[0], st.tile[1], st.tile[2], st.tile[3])
        idx, srs, scs = [], [], []
        for k, slab in enumerate(slabs):
            sr = np.asarray(st.shift_row[k], np.int64)
            sc = np.asarray(st.shift_col[k], np.int64)
            if sr.shape != (slab.shape[0],) or sc.shape != (slab.shape[1],) or (
                sr.size and sr.min() < 0) or (sc.size and sc.min() < 0):
                raise LfzError(f"{name}: stage {j} slab {k}: invalid shift tables")
            grid = tiled_grid_shape(slab.shape, tile, sr, sc)
            raw = section(f"indices {j}/{k}", int(np.prod(grid)) * st.index_bytes)
            order = st.index_order
            a = _index_from_raw(raw, st.index_bytes, st.byte_planes,
                                tuple(grid[i] for i in order))
            a = np.ascontiguousarray(np.transpose(a, np.argsort(order)))
            if a.size and int(a.max()) >= st.n_codewords:
                raise LfzError(f"{name}: stage {j} slab {k}: index beyond the codebook")
            idx.append(a)
            srs.append(sr)
            scs.append(sc)
        stages.append(VQStage(tile, codebooks[j], idx, srs, scs))
    prediction = _read_prediction(header, slabs, section, name)
    depth = _read_depth(header, slabs, section, name)
    if pos != end:
        raise LfzError(f"{name}: {end - pos} unexpected bytes after the last section")
    bg = header.background_rgb
    try:
        source = VQSource(slabs, stages, (bg[0], bg[1], bg[2]), dict(header.metadata),
                          prediction)
    except GeometryError as exc:
        raise LfzError(f"{name}: inconsistent sections: {exc}") from exc
    # the depth channel rides on the source (renderers read ``getattr(src, "depth", None)``)
    object.__setattr__(source, "depth", depth)
    return source, header, read


def _depth_sections(
    slabs: list[LightSlab], depth: list[SlabDepth | None] | None
) -> tuple[DepthHeader | None, list[bytes]]:
    if depth is None or all(d is None for d in depth):
        return None, []
    if len(depth) != len(slabs):
        raise ValueError(f"{len(depth)} depth entries for {len(slabs)} slabs")
    ranges: list[list[float] | None] = []
    sections: list[bytes] = []
    for slab, d in zip(slabs, depth, strict=True):
        if d is None:
            ranges.append(None)
            continue
        if tuple(d.disparity.shape) != slab.shape:
            raise ValueError(f"{slab.name}: depth {d.disparity.shape} != slab {slab.shape}")
        rng, views = encode_slab(d, MIN_STEP)
        ranges.append(rng)
        sections += views
    header = DepthHeader(codec=DEPTH_CODEC, ranges=ranges, min_step=MIN_STEP)  # type: ignore[arg-type]
    return header, sections


def _read_depth(header: Header, slabs: list[LightSlab], section: Any,
                name: str) -> list[SlabDepth | None] | None:
    """Decode every view's depth (on open: about 3 bytes of zstd output per sample)."""
    h = header.depth
    if h is None:
        return None
    if header.version < DEPTH_CONTAINER_VERSION or len(h.ranges) != len(slabs):
        raise LfzError(f"{name}: depth table for the wrong number of slabs or version")
    out: list[SlabDepth | None] = []
    for k, (slab, rng) in enumerate(zip(slabs, h.ranges, strict=True)):
        if rng is None:
            out.append(None)
            continue
        if len(rng) != 2 or not (np.isfinite(rng[0]) and np.isfinite(rng[1]) and rng[0] <= rng[1]):
            raise LfzError(f"{name}: slab {k}: invalid depth range {rng}")
        nv, nu, nt, ns = slab.shape
        views = [section(f"depth {k}/{iv}/{iu}", 3 * nt * ns, h.entropy)
                 for iv in range(nv) for iu in range(nu)]
        out.append(decode_slab(views, slab.shape, float(rng[0]), float(rng[1]), h.min_step))
    return out


def _read_prediction(header: Header, slabs: list[LightSlab], section: Any,
                     name: str) -> ViewPrediction | None:
    p = header.prediction
    if p is None:
        return None
    refs, uvs, entries = [], [], []
    for k, slab in enumerate(slabs):
        nt, ns = slab.shape[2:]
        imgs = []
        for i, (blen, crc) in enumerate(zip(p.ref_bytes[k], p.ref_crc[k], strict=True)):
            blob = section(f"reference {k}/{i}", blen)
            try:
                img = decode_ref(blob, (nt, ns))
            except RefCodecError as exc:
                raise LfzError(f"{name}: slab {k} reference {i}: {exc}") from exc
            if ref_crc(img) != crc:
                raise LfzError(f"{name}: slab {k} reference {i} decodes differently here than "
                               "when it was written (WebP decoder mismatch)")
            imgs.append(img)
        refs.append(np.stack(imgs))
        uvs.append(np.asarray(p.ref_uv[k], np.int64).reshape(-1, 2))
        grid = block_grid_shape(slab.shape, p.block_uv, p.block_st)
        n = int(np.prod(grid))
        b = np.frombuffer(section(f"prediction entries {k}", 2 * n), np.uint8)
        entries.append(((b[:n].astype(np.uint16) << 8) | b[n:].astype(np.uint16)).reshape(grid))
    return ViewPrediction(refs, uvs, entries, p.block_uv, p.block_st, p.n_disp, p.phase_step)
