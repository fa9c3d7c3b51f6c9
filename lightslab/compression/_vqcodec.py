"""Training (k-means) and encoding (nearest codeword) of the VQ stages.

Determinism: the training subset, the k-means seed and the chunking of the encoding pass
are fixed by the settings alone, and each chunk's nearest-codeword search is exact, so the
in-process and the dask.distributed paths give byte-identical files.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from lightslab.lightfield import F32, LightField, Tile, ViewPrediction, VQSource, VQStage, tiled_grid_shape

from ._settings import CompressionSettings
from ._tiles import grid_to_tiles, sheared_grid

Progress = Callable[[str, int, int], None]

# BT.601 full-range RGB -> YCbCr (offsets dropped: k-means is translation-invariant).
_RGB_TO_YCC = np.array(
    [[0.299, 0.587, 0.114], [-0.168736, -0.331264, 0.5], [0.5, -0.418688, -0.081312]],
    dtype=np.float64,
)
_YCC_TO_RGB = np.linalg.inv(_RGB_TO_YCC)
# RGB squared error per unit squared error of Y, Cb, Cr (column norms of the inverse).
_YCC_WEIGHT = np.sqrt((_YCC_TO_RGB**2).sum(axis=0))


def _faiss() -> Any:
    """faiss on both cores by default; ``LIGHTSLAB_FAISS_THREADS`` overrides (results do
    not depend on it: assignment is exact and centroid sums run in point order)."""
    import os

    import faiss

    want = int(os.environ.get("LIGHTSLAB_FAISS_THREADS", "2"))
    faiss.omp_set_num_threads(max(1, min(want, os.cpu_count() or 1)))
    return faiss


# -- colour spaces for training ---------------------------------------------------------------
def _chroma_pool(tile: Tile) -> bool:
    return tile[2] % 2 == 0 and tile[3] % 2 == 0


def to_train_space(x: F32, tile: Tile, colour: str) -> F32:
    """(N, n, 3) RGB tile samples -> (N, d) training vectors."""
    N, n, _ = x.shape
    if colour == "rgb":
        return np.ascontiguousarray(x.reshape(N, n * 3), dtype=np.float32)
    ycc = (x.astype(np.float32) @ _RGB_TO_YCC.T.astype(np.float32)) * _YCC_WEIGHT.astype(
        np.float32
    )
    y = ycc[..., 0]
    V, U, T, S = tile
    c = ycc[..., 1:].reshape(N, V, U, T, S, 2)
    if _chroma_pool(tile):
        c = c.reshape(N, V, U, T // 2, 2, S // 2, 2, 2).mean(axis=(4, 6)) * 2.0  # keep MSE scale
    return np.ascontiguousarray(np.concatenate([y, c.reshape(N, -1)], axis=1), dtype=np.float32)


def from_train_space(v: F32, tile: Tile, colour: str) -> NDArray[np.float64]:
    """(K, d) training-space codewords -> (K, n, 3) RGB per tile sample."""
    V, U, T, S = tile
    n = V * U * T * S
    K = v.shape[0]
    if colour == "rgb":
        return v.reshape(K, n, 3).astype(np.float64)
    y = v[:, :n].astype(np.float64)
    c = v[:, n:].astype(np.float64)
    if _chroma_pool(tile):
        c = c.reshape(K, V, U, T // 2, 1, S // 2, 1, 2) / 2.0
        c = np.broadcast_to(c, (K, V, U, T // 2, 2, S // 2, 2, 2))
    c = c.reshape(K, n, 2)
    ycc = np.concatenate([y[..., None], c], axis=-1) / _YCC_WEIGHT
    return ycc @ _YCC_TO_RGB.T


# -- the tiles of a light field ---------------------------------------------------------------
@dataclass
class TiledField:
    """Per slab: the stage grid shape, shifts, and a lazily cut tile array."""

    lf: LightField
    tile: Tile
    shift_row: list[NDArray[np.int64]]
    shift_col: list[NDArray[np.int64]]
    grids: list[tuple[int, int, int, int]] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.grids = [
            tiled_grid_shape(s.shape, self.tile, self.shift_row[k], self.shift_col[k])
            for k, s in enumerate(self.lf.slabs)
        ]

    def n_tiles(self, k: int) -> int:
        return int(np.prod(self.grids[k]))

    def rows_tiles(self, k: int) -> int:
        """Tiles per tile-row of the v axis (the chunking unit)."""
        return int(np.prod(self.grids[k][1:]))

    def tiles(self, k: int, vt0: int, vt1: int) -> NDArray[np.uint8]:
        """Tiles of v tile-rows ``vt0..vt1`` of slab ``k``: (N, n, 3) uint8."""
        V = self.tile[0]
        arr = self.lf.samples[k]
        nv = self.lf.slabs[k].shape[0]
        rows = np.clip(np.arange(vt0 * V, vt1 * V), 0, nv - 1)  # edge replication in v
        part = np.asarray(arr[int(rows.min()) : int(rows.max()) + 1])[rows - rows.min()]
        part = part[..., :3]
        sr = self.shift_row[k][rows]
        grid = sheared_grid(part, (1, *self.tile[1:]), sr, self.shift_col[k])
        # pad the st/uv axes exactly as the whole slab's grid would be
        _, NUt, NTt, NSt = self.grids[k]
        grid = _pad_to(grid, (len(rows), NUt * self.tile[1], NTt * self.tile[2],
                              NSt * self.tile[3]))
        return grid_to_tiles(grid, self.tile)

    def chunks(self, chunk_tiles: int) -> list[tuple[int, int, int]]:
        """Deterministic ``(k, vt0, vt1)`` chunks of about ``chunk_tiles`` tiles each."""
        out = []
        for k in range(len(self.lf.slabs)):
            per = max(1, chunk_tiles // max(1, self.rows_tiles(k)))
            for vt0 in range(0, self.grids[k][0], per):
                out.append((k, vt0, min(self.grids[k][0], vt0 + per)))
        return out


def _pad_to(grid: NDArray[Any], shape: tuple[int, int, int, int]) -> NDArray[Any]:
    pads = [(0, want - have) for have, want in zip(grid.shape[:4], shape, strict=True)]
    if all(p == (0, 0) for p in pads):
        return grid
    return np.pad(grid, [*pads, (0, 0)], mode="edge")


# -- shear ------------------------------------------------------------------------------------
def estimate_shear(samples: Any, candidates: NDArray[np.float64] | None = None) -> float:
    """Disparity (st pixels per uv step) that best aligns neighbouring views of one slab.

    Scores each candidate by the mean absolute difference of adjacent views (u and v)
    after the integer shifts that shearing would apply; a few views suffice.
    """
    a = np.asarray(samples)
    nv, nu = a.shape[:2]
    if candidates is None:
        candidates = np.arange(-2.0, 2.01, 0.25)
    iv = np.unique(np.linspace(0, nv - 1, min(nv, 4)).round().astype(int))
    iu = np.unique(np.linspace(0, nu - 1, min(nu, 4)).round().astype(int))
    best, best_err = 0.0, math.inf
    for d in candidates:
        err, cnt = 0.0, 0
        for v in iv:
            for u in iu:
                for dv, du in ((0, 1), (1, 0)):
                    v2, u2 = v + dv, u + du
                    if v2 >= nv or u2 >= nu:
                        continue
                    sr = round(-d * v2) - round(-d * v)
                    sc = round(-d * u2) - round(-d * u)
                    A = a[v, u].astype(np.float32)
                    B = a[v2, u2].astype(np.float32)
                    # grid position g holds view 1's pixel g - s1 and view 2's g - s2:
                    # view 1 at x meets view 2 at x - (s2 - s1)
                    A = A[max(0, sr) : A.shape[0] - max(0, -sr), max(0, sc) : A.shape[1]
                          - max(0, -sc)]
                    B = B[max(0, -sr) : B.shape[0] - max(0, sr), max(0, -sc) : B.shape[1]
                          - max(0, sc)]
                    if A.size:
                        err += float(np.abs(A - B).mean())
                        cnt += 1
        if cnt and err / cnt < best_err - 1e-9:
            best, best_err = float(d), err / cnt
    return best


def shear_shifts(disparity: float, n: int) -> NDArray[np.int64]:
    """Non-negative integer st shifts that shear tiles along ``disparity`` px/uv step."""
    s = np.round(-disparity * np.arange(n)).astype(np.int64)
    return s - s.min()


# -- training ---------------------------------------------------------------------------------
def _unique_rows(x: NDArray[np.uint8]) -> NDArray[np.uint8]:
    flat = np.ascontiguousarray(x.reshape(x.shape[0], -1))
    view = flat.view(np.dtype((np.void, flat.shape[1] * flat.itemsize)))
    _, first = np.unique(view, return_index=True)
    return flat[np.sort(first)].reshape(-1, *x.shape[1:])


def kmeans(train: F32, k: int, niter: int, seed: int) -> F32:
    """faiss k-means (Lloyd, float32, both cores); ``len(train) >= k`` required."""
    faiss = _faiss()
    km = faiss.Kmeans(
        train.shape[1], k, niter=niter, seed=seed + 1, verbose=False,
        max_points_per_centroid=256, min_points_per_centroid=1,
    )
    km.train(np.ascontiguousarray(train, dtype=np.float32))
    return np.asarray(km.centroids, dtype=np.float32).reshape(k, -1)


IVF_MIN_CODEWORDS = 2048


def nearest(x: F32, codebook: F32, search: str = "auto") -> NDArray[np.int64]:
    """Nearest codeword (L2) of each row of ``x``.

    ``search="exact"``: brute force. ``"ivf"`` (``"auto"`` picks it from
    ``IVF_MIN_CODEWORDS`` codewords up): an inverted file over the codebook (4 sqrt(K)
    lists, 1/16 of them probed), far faster for big codebooks, deterministic, and still
    exact for any vector that *is* a codeword.
    """
    cb = np.ascontiguousarray(codebook, dtype=np.float32)
    q = np.ascontiguousarray(x, dtype=np.float32)
    ids = _exact_matches(q, cb)
    todo = np.flatnonzero(ids < 0)
    if todo.size:
        ids[todo] = _search(q[todo], cb, search)
    return ids


def _exact_matches(q: F32, cb: F32) -> NDArray[np.int64]:
    """Ids of the codewords that rows of ``q`` equal exactly (-1 elsewhere); every value
    here is an integer (samples and integer codewords), so int16 keys are exact."""
    d = cb.shape[1]
    key_t = np.dtype((np.void, 2 * d))
    cbk = np.ascontiguousarray(cb.astype(np.int16)).view(key_t).ravel()
    qk = np.ascontiguousarray(q.astype(np.int16)).view(key_t).ravel()
    order = np.argsort(cbk, kind="stable")
    pos = np.clip(np.searchsorted(cbk[order], qk), 0, len(cbk) - 1)
    hit = cbk[order][pos] == qk
    return np.where(hit, order[pos], -1).astype(np.int64)


def _search(q: F32, cb: F32, search: str) -> NDArray[np.int64]:
    faiss = _faiss()
    K, d = cb.shape
    if search == "exact" or (search == "auto" and K < IVF_MIN_CODEWORDS) or K < 64:
        index = faiss.IndexFlatL2(d)
        index.add(cb)
    else:
        nlist = int(4 * math.sqrt(K))
        quant = faiss.IndexFlatL2(d)
        index = faiss.IndexIVFFlat(quant, d, nlist)
        index.cp.seed = 1234
        index.cp.niter = 10
        index.cp.min_points_per_centroid = 1  # a few codewords per list is the point: no warning
        index.train(cb)
        index.add(cb)
        index.nprobe = max(1, nlist // 16)
    _, ids = index.search(q, 1)
    ids = ids[:, 0]
    if (ids < 0).any():  # an empty probe (cannot happen for exact search): fall back
        bad = ids < 0
        flat = faiss.IndexFlatL2(d)
        flat.add(cb)
        ids[bad] = flat.search(q[bad], 1)[1][:, 0]
    return ids.astype(np.int64)


def order_codebook(cb: NDArray[np.int16]) -> NDArray[np.int64]:
    """Permutation sorting codewords along their first principal axis."""
    K = cb.shape[0]
    if K <= 2:
        return np.arange(K)
    x = cb.reshape(K, -1).astype(np.float64)
    x = x - x.mean(axis=0)
    _, _, vt = np.linalg.svd(x, full_matrices=False)
    p = x @ vt[0]
    if p[np.argmax(np.abs(p))] < 0:  # a fixed sign, for determinism
        p = -p
    return np.argsort(p, kind="stable")


@dataclass
class TrainResult:
    codebooks: list[NDArray[np.int16]]  # per stage (K, n, 3) in sample space
    train_s: float
    n_train: int
    code_bits: list[NDArray[np.float32]] = field(default_factory=list)  # per stage -log2 p


def code_lengths(ids: NDArray[np.int64], k: int) -> NDArray[np.float32]:
    """Ideal code length (bits) of each codeword from its use by the training tiles
    (add-one smoothed): the rate term of entropy-constrained encoding."""
    counts = np.bincount(ids, minlength=k).astype(np.float64) + 1.0
    return (-np.log2(counts / counts.sum())).astype(np.float32)


def train_codebooks(
    tf: TiledField, settings: CompressionSettings, progress: Progress | None = None
) -> TrainResult:
    """Draw the training tiles (seeded), then train each stage on what the previous left."""
    t0 = time.perf_counter()
    rng = np.random.default_rng(settings.seed)
    counts = [tf.n_tiles(k) for k in range(len(tf.lf.slabs))]
    total = int(sum(counts))
    kmax = max(settings.stage_codebooks)
    n_train = min(total, max(math.ceil(settings.train_fraction * total), 4 * kmax))
    pick = np.sort(rng.choice(total, size=n_train, replace=False))
    parts = []
    offs = np.concatenate([[0], np.cumsum(counts)])
    for k in range(len(counts)):
        sel = pick[(pick >= offs[k]) & (pick < offs[k + 1])] - offs[k]
        if not sel.size:
            continue
        per = tf.rows_tiles(k)
        for vt in np.unique(sel // per):
            rows = tf.tiles(k, int(vt), int(vt) + 1)
            parts.append(rows[sel[(sel // per) == vt] - vt * per])
    train_u8 = np.concatenate(parts)
    colour = "ycc" if settings.mode == "ycc" else "rgb"
    x = train_u8.astype(np.float32)
    recon = np.zeros_like(x)
    codebooks: list[NDArray[np.int16]] = []
    bits: list[NDArray[np.float32]] = []
    for j, k_req in enumerate(settings.stage_codebooks):
        if progress:
            progress("train", j, len(settings.stage_codebooks))
        resid = x - recon
        cb = _train_stage(resid, train_u8 if j == 0 else None, tf, k_req, settings, colour, j)
        if settings.ordered:
            cb = cb[order_codebook(cb)]
        codebooks.append(cb)
        ids = nearest(resid.reshape(len(x), -1), cb.reshape(cb.shape[0], -1).astype(np.float32),
                      settings.search)
        bits.append(code_lengths(ids, cb.shape[0]))
        if settings.rd_lambda > 0:  # the next stage trains on what rate-aware coding leaves
            ids = rd_select(resid.reshape(len(x), -1),
                            cb.reshape(cb.shape[0], -1).astype(np.float32), bits[-1],
                            settings.rd_lambda)
        recon = recon + cb[ids].astype(np.float32)
    if progress:
        progress("train", len(codebooks), len(codebooks))
    return TrainResult(codebooks, time.perf_counter() - t0, int(n_train), bits)


RD_CANDIDATES = 16


def rd_select(x: F32, codebook: F32, bits: NDArray[np.float32], lam: float) -> NDArray[np.int64]:
    """Entropy-constrained choice: among the ``RD_CANDIDATES`` nearest codewords (exact
    search), the one
    minimising ``squared error + lam * code bits`` (``lam`` in squared sample levels per
    bit, summed over the tile). The decoder is unchanged; only the index statistics (and
    so the entropy-coded file) shrink, at a controlled cost in error."""
    cb = np.ascontiguousarray(codebook, dtype=np.float32)
    q = np.ascontiguousarray(x, dtype=np.float32)
    m = min(RD_CANDIDATES, cb.shape[0])
    faiss = _faiss()
    index = faiss.IndexFlatL2(cb.shape[1])
    index.add(cb)
    dist, ids = index.search(q, m)
    cost = dist + np.float32(lam) * bits[np.maximum(ids, 0)]
    cost[ids < 0] = np.inf
    pick = np.argmin(cost, axis=1)
    return ids[np.arange(len(q)), pick].astype(np.int64)


def _train_stage(
    resid: F32,
    train_u8: NDArray[np.uint8] | None,
    tf: TiledField,
    k_req: int,
    settings: CompressionSettings,
    colour: str,
    j: int,
) -> NDArray[np.int16]:
    signed = train_u8 is None or train_u8.dtype.kind == "i"  # residuals (later stages, predictive)
    lo, hi = (-255, 255) if signed else (0, 255)
    if train_u8 is not None:
        uniq = _unique_rows(train_u8)
        if uniq.shape[0] <= k_req:
            # So few distinct tiles that the whole field may be exact: check all of it.
            all_u = _unique_rows(
                np.concatenate([tf.tiles(k, 0, tf.grids[k][0]) for k in range(len(tf.grids))])
            )
            if all_u.shape[0] <= k_req:
                return all_u.astype(np.int16)
    k = min(k_req, resid.shape[0])
    v = to_train_space(resid, tf.tile, colour)
    cent = kmeans(v, k, settings.niter, settings.seed + j) if k > 1 else v.mean(0, keepdims=True)
    rgb = from_train_space(cent.astype(np.float32), tf.tile, colour)
    return np.clip(np.round(rgb), lo, hi).astype(np.int16)


# -- encoding ---------------------------------------------------------------------------------
def encode_chunk(
    tiles_u8: NDArray[Any], codebooks: list[NDArray[np.int16]], search: str = "auto",
    code_bits: list[NDArray[np.float32]] | None = None, rd_lambda: float = 0.0,
) -> list[Any]:
    """Indices of every stage for a chunk of tiles (N, n, 3): the residual chain
    (entropy-constrained with ``rd_lambda > 0``, see :func:`rd_select`)."""
    x = tiles_u8.reshape(tiles_u8.shape[0], -1).astype(np.float32)
    out = []
    for j, cb in enumerate(codebooks):
        cbf = cb.reshape(cb.shape[0], -1).astype(np.float32)
        if rd_lambda > 0 and code_bits is not None:
            ids = rd_select(x, cbf, code_bits[j], rd_lambda)
        else:
            ids = nearest(x, cbf, search)
        x = x - cbf[ids]
        out.append(ids.astype(np.uint16 if cb.shape[0] <= 65536 else np.uint32))
    return out


def _chunk_task(tf: TiledField, chunk: tuple[int, int, int], codebooks: list[Any],
                search: str, rd: tuple[Any, float]) -> list[Any]:
    k, vt0, vt1 = chunk
    return encode_chunk(tf.tiles(k, vt0, vt1), codebooks, search, *rd)


def encode_all(
    tf: TiledField,
    codebooks: list[NDArray[np.int16]],
    settings: CompressionSettings,
    scheduler: str | Any | None = None,
    progress: Progress | None = None,
    code_bits: list[NDArray[np.float32]] | None = None,
) -> list[list[NDArray[np.integer]]]:
    """``indices[stage][slab]`` grids. ``scheduler``: None (in-process), a dask.distributed
    ``Client``, or a scheduler address. ``code_bits`` (from training) are needed when
    ``settings.rd_lambda > 0``."""
    chunks = tf.chunks(settings.chunk_tiles)
    results: list[list[Any]] = []
    rd = (code_bits, settings.rd_lambda if code_bits else 0.0)
    for i, r in enumerate(_run_chunks(tf, chunks, codebooks, scheduler, settings.search, rd)):
        results.append(r)
        if progress:
            progress("encode", i + 1, len(chunks))
    out: list[list[NDArray[np.integer]]] = []
    for j in range(len(codebooks)):
        per_slab = []
        for k in range(len(tf.grids)):
            parts = [r[j] for (kk, _, _), r in zip(chunks, results, strict=True) if kk == k]
            per_slab.append(np.concatenate(parts).reshape(tf.grids[k]))
        out.append(per_slab)
    return out


def _run_chunks(
    tf: TiledField, chunks: list[tuple[int, int, int]], codebooks: list[Any],
    scheduler: str | Any | None, search: str, rd: tuple[Any, float],
) -> Iterator[list[Any]]:
    if scheduler is None:
        for c in chunks:
            yield _chunk_task(tf, c, codebooks, search, rd)
        return
    from distributed import Client

    own = isinstance(scheduler, str)
    client = Client(scheduler) if own else scheduler
    try:
        cb_future = client.scatter(codebooks, broadcast=True)
        futures = []
        for c in chunks:
            k, vt0, vt1 = c
            futures.append(client.submit(encode_chunk, tf.tiles(k, vt0, vt1), cb_future,
                                         search, *rd, pure=False))
        for f in futures:  # in chunk order, so the result never depends on timing
            yield f.result()
    finally:
        if own:
            client.close()


def build_source(
    tf: TiledField, codebooks: list[NDArray[np.int16]], indices: list[list[Any]],
    metadata: dict[str, Any] | None = None, prediction: ViewPrediction | None = None,
) -> VQSource:
    stages = [
        VQStage(tf.tile, cb, indices[j], list(tf.shift_row), list(tf.shift_col))
        for j, cb in enumerate(codebooks)
    ]
    return VQSource(list(tf.lf.slabs), stages, tuple(tf.lf.background_rgb),  # type: ignore[arg-type]
                    dict(metadata or {}), prediction)
