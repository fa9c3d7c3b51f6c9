"""The compression benchmark's speeds: random access into a ``.lfz`` file and uvst render
time from it, each as a ratio against a baseline measured in the same run.

Random access: the batch API (``VQSource.fetch_many``, all cores, filling one preallocated
``out=`` array per file as a repeated caller would) against numpy fancy indexing of the raw
arrays and against the machine's bare-gather ceiling over the file's working set (one random
uint64 load per sample over as many bytes as the fetch's arrays hold, no arithmetic); the
renderer's inlined fetch in a numba loop against raw samples through the same loop. The
issue's line: at least 200 M samples/s for the paper's layouts (one index and one codeword
load: ``paper_2222``, ``paper_1122``), at least half the ceiling for the others; the table
also gives each figure against a bare gather that prefetches (the stricter ceiling).
"""

from __future__ import annotations

import math
import os
import time
from typing import Any

import numba as nb
import numpy as np

from lightslab.lightfield import LightField, RawSource
from lightslab.lightfield.sources import prefetch

PAPER_LAYOUTS = ("paper_2222", "paper_1122")
PAPER_LINE_MSPS = 200.0  # the paper's layouts: at least this, M samples/s
CEILING_LINE = 0.5  # every other layout: at least this fraction of the gather ceiling


@nb.njit(cache=True)
def _ra_loop(fetch: Any, src: Any, dims: Any, n: int, seed: int) -> np.uint64:
    """``n`` fetches at uniformly random (k, iv, iu, row, col), drawn in the loop by
    xorshift64 and multiply-shift (no memory traffic, no division); returns an xor."""
    x = np.uint64(seed * 2 + 1)
    acc = np.uint64(0)
    nsl = np.uint64(dims.shape[0])
    a, b, c = np.uint64(13), np.uint64(7), np.uint64(17)
    m16, s16, s32 = np.uint64(0xFFFF), np.uint64(16), np.uint64(32)
    for _ in range(n):
        x ^= x << a
        x ^= x >> b
        x ^= x << c
        k = np.int64(((x & m16) * nsl) >> s16)
        iv = np.int64((((x >> s16) & m16) * np.uint64(dims[k, 0])) >> s16)
        iu = np.int64((((x >> s32) & m16) * np.uint64(dims[k, 1])) >> s16)
        x ^= x << a
        x ^= x >> b
        x ^= x << c
        r = np.int64(((x & m16) * np.uint64(dims[k, 2])) >> s16)
        col = np.int64((((x >> s16) & m16) * np.uint64(dims[k, 3])) >> s16)
        acc ^= np.uint64(fetch(src, k, iv, iu, r, col))
    return acc


@nb.njit(parallel=True, cache=True)
def _ra_parallel(fetch: Any, src: Any, dims: Any, n: int, threads: int) -> Any:
    out = np.zeros(threads, np.uint64)
    for t in nb.prange(threads):
        out[t] = _ra_loop(fetch, src, dims, n // threads, t + 1)
    return out


def random_access_msps(source: Any, n: int, threads: int = 1, repeats: int = 3) -> float:
    """In-kernel random-access throughput, M samples/s, on ``threads`` threads: the fetch
    the renderer inlines, at coordinates drawn inside the loop."""
    dims = np.array([s.shape for s in source.slabs], dtype=np.int64)
    _ra_parallel(source.numba_fetch, source.numba_src, dims, 1000, threads)  # compile
    best = math.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        if threads == 1:
            _ra_loop(source.numba_fetch, source.numba_src, dims, n, 1)
        else:
            _ra_parallel(source.numba_fetch, source.numba_src, dims, n, threads)
        best = min(best, time.perf_counter() - t0)
    return n / best / 1e6


def random_queries(lf: LightField, n: int, seed: int = 0) -> np.ndarray:
    """(n, 5) int64 ``(k, iv, iu, row, col)``, uniform over every slab's samples."""
    rng = np.random.default_rng(seed)
    dims = np.array([s.shape for s in lf.slabs], dtype=np.int64)
    sizes = dims.prod(axis=1)
    k = rng.choice(len(dims), n, p=sizes / sizes.sum())
    cols = [(rng.random(n) * dims[k, j]).astype(np.int64) for j in range(4)]
    return np.stack([k, *cols], axis=1)


def _best_msps(fn: Any, n: int, repeats: int = 3) -> float:
    fn()  # compile / warm
    best = math.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return n / best / 1e6


def interleaved_msps(fns: dict[str, Any], n: int, rounds: int = 9) -> dict[str, float]:
    """M samples/s of each of ``fns`` (each call handles ``n`` samples), best of ``rounds``
    rounds that call every one in turn: a shared machine's load then weighs on all of them
    alike, so their ratios hold where their absolute figures drift."""
    for fn in fns.values():
        fn()  # compile / warm
    best = dict.fromkeys(fns, math.inf)
    for _ in range(rounds):
        for name, fn in fns.items():
            t0 = time.perf_counter()
            fn()
            best[name] = min(best[name], time.perf_counter() - t0)
    return {name: n / t / 1e6 for name, t in best.items()}


@nb.njit(parallel=True, cache=True)
def _gather(a: Any, idx: Any, out: Any) -> None:
    n = idx.shape[0]
    for ch in nb.prange((n + 2047) // 2048):
        for j in range(ch * 2048, min(n, ch * 2048 + 2048)):
            out[j] = a[idx[j]]


@nb.njit(parallel=True, cache=True)
def _gather_prefetched(a: Any, idx: Any, out: Any) -> None:
    """:func:`_gather` with every address of a chunk prefetched in a pass before the loads,
    as the batch fetch loops do (their passes prefetch the next pass's addresses)."""
    n = idx.shape[0]
    for ch in nb.prange((n + 2047) // 2048):
        hi = min(n, ch * 2048 + 2048)
        for j in range(ch * 2048, hi):
            prefetch(a, idx[j])
        for j in range(ch * 2048, hi):
            out[j] = a[idx[j]]


def working_set_bytes(source: Any) -> int:
    """Bytes of the arrays a random fetch of ``source`` may touch (its numba data)."""
    return int(sum(a.nbytes for a in source.packed_src if isinstance(a, np.ndarray)))


@nb.njit(parallel=True, cache=True)
def _bare_fetch(a: Any, kvurc: Any, dims: Any, bad: Any, out: Any) -> None:
    """The least a ``fetch_many`` call can do: each ``(k, iv, iu, row, col)`` row read and
    bounds-tested as the fetch loops do, its raw-array address computed, and one load from
    ``a`` (the address folded into ``a``'s power-of-two length), prefetched a pass ahead, in
    the loops' chunks."""
    n = kvurc.shape[0]
    nsl1 = dims.shape[0] - 1
    nv, nu, nt, ns = dims[0, 0], dims[0, 1], dims[0, 2], dims[0, 3]
    mask = np.uint64(a.shape[0] - 1)
    for ch in nb.prange((n + 2047) // 2048):
        lo = ch * 2048
        m = min(n, lo + 2048) - lo
        addr = np.empty(2048, np.uint64)
        flag = np.int64(0)
        for j in range(m):
            k, iv, iu, r, c = kvurc[lo + j, 0], kvurc[lo + j, 1], kvurc[lo + j, 2], \
                kvurc[lo + j, 3], kvurc[lo + j, 4]
            flag |= (k | (nsl1 - k) | iv | (nv - 1 - iv) | iu | (nu - 1 - iu) | r
                     | (nt - 1 - r) | c | (ns - 1 - c))
            x = np.uint64((((k * nv + iv) * nu + iu) * nt + r) * ns + c) & mask
            addr[j] = x
            prefetch(a, x)
        if flag < 0:
            bad[0] = lo
            continue
        for j in range(m):
            out[lo + j] = a[addr[j]]


def bare_fetch_fn(q: np.ndarray, dims: np.ndarray, nbytes: int) -> Any:
    """The bare fetch's ceiling (:func:`_bare_fetch`) over ``nbytes`` of data, as a call over
    the samples ``q`` (N, 5) of slabs of shape ``dims[0]``: what any layout's
    ``fetch_many`` costs at the least, reading the same coordinates and writing the same
    uint32 per sample with one load. Were it below half the bare gather, that line would be
    out of reach for every layout."""
    size = 1 << max(int(nbytes // 4 - 1).bit_length(), 1)
    a = np.ones(size, np.uint32)
    qq = np.ascontiguousarray(q, np.int64)
    d = np.ascontiguousarray(dims, np.int64)
    bad = np.full(1, -1, np.int64)
    out = np.empty(len(qq), np.uint32)
    return lambda: _bare_fetch(a, qq, d, bad, out)


def gather_ceiling_fns(nbytes: int, n: int) -> dict[str, Any]:
    """This machine's ceiling for random access into ``nbytes`` of decoded data, as two
    calls that each make ``n`` samples: one uint64 load per sample at uniform random
    offsets, on all cores, no address arithmetic, into a preallocated output. ``plain``
    loads in one loop: the bare gather the issue's line is stated against (at least half
    of it). ``prefetched`` prefetches each chunk's addresses first, as the fetch loops do:
    the stricter ceiling: up to 2.7x ``plain`` on files larger than the caches, about the
    same on files in cache. A fetch that touches
    all of its data cannot beat ``prefetched``; one whose data sits near the L3 size can,
    where parts of it (padding) are rarely read."""
    a = np.ones(max(nbytes // 8, 1), np.uint64)
    idx = np.random.default_rng(1).integers(0, len(a), n)
    out = np.empty(n, np.uint64)
    return {"plain": lambda: _gather(a, idx, out),
            "prefetched": lambda: _gather_prefetched(a, idx, out)}


def fetch_speeds(src: Any, q: np.ndarray, rounds: int = 9,
                 extra: dict[str, Any] | None = None) -> dict[str, float]:
    """``fetch_many`` on the samples ``q`` into one reused ``out=`` array, bounds-checked
    (``checked``) and ``check=False`` (``unchecked``), interleaved with the bare gathers over
    the source's working set (:func:`gather_ceiling_fns`) and any ``extra`` calls, best of
    ``rounds``: M samples/s by name."""
    out = np.empty(len(q), np.uint32)
    fns = {"checked": lambda: src.fetch_many(q, out=out),
           "unchecked": lambda: src.fetch_many(q, check=False, out=out),
           **gather_ceiling_fns(working_set_bytes(src), len(q)), **(extra or {})}
    return interleaved_msps(fns, len(q), rounds)


def raw_fancy_index_msps(lf: LightField, q: np.ndarray) -> float:
    """The baseline for ``fetch_many``: numpy fancy indexing of the raw arrays, M samples/s."""
    arrays = [np.asarray(a) for a in lf.samples]
    groups = [(k, np.flatnonzero(q[:, 0] == k)) for k in range(len(arrays))]
    out = np.empty((len(q), 3), np.uint8)

    def run() -> None:
        for k, sel in groups:
            qq = q[sel]
            out[sel] = arrays[k][qq[:, 1], qq[:, 2], qq[:, 3], qq[:, 4], :3]

    return _best_msps(run, len(q))


def bench_camera(lf: LightField, size: int = 512) -> Any:
    """A pinhole ``size`` x ``size`` behind slab 0's uv plane, a quarter of the uv-st
    distance back, looking at the st centre and framing the st quadrilateral."""
    from lightslab.lightfield import PinholeCamera, look_at

    slab = lf.slabs[0]
    uvc = slab.uv.tex_to_xyzw(np.array([0.5, 0.5]))
    stc = slab.st.tex_to_xyzw(np.array([0.5, 0.5]))
    uvc = uvc[:3] / uvc[3]
    stc = stc[:3] / stc[3]
    axis = stc - uvc
    eye = uvc - 0.25 * axis
    up = np.array([0.0, 1.0, 0.0]) if abs(axis[1]) < 0.9 * np.linalg.norm(axis) else np.array(
        [1.0, 0.0, 0.0])
    corners = slab.st.corners_xyzw[:, :3] / slab.st.corners_xyzw[:, 3:4]
    half = 0.5 * float(np.max(np.linalg.norm(corners - stc, axis=1)))
    f = 0.5 * size * float(np.linalg.norm(stc - eye)) / max(half, 1e-9)
    return PinholeCamera(f, f, (size - 1) / 2, (size - 1) / 2, size, size,
                         look_at(eye, stc, up))


def render_pair_ms(source: Any, raw: Any, camera: Any, rounds: int = 12) -> tuple[float, float]:
    """uvst render ms of ``source`` and of ``raw``, interleaved, best of ``rounds`` each
    (the machine is shared: interleaving keeps both under the same load)."""
    from lightslab.viewer import render_camera

    render_camera(source, camera, mode="uvst")
    render_camera(raw, camera, mode="uvst")
    best = [math.inf, math.inf]
    for _ in range(rounds):
        for i, s in enumerate((source, raw)):
            t0 = time.perf_counter()
            render_camera(s, camera, mode="uvst")
            best[i] = min(best[i], time.perf_counter() - t0)
    return best[0] * 1e3, best[1] * 1e3


class SpeedBaselines:
    """One set's baselines, measured once: raw fancy indexing, raw samples through the
    numba loop (1 and all threads), the benchmark camera and its raw render."""

    def __init__(self, lf: LightField, n_queries: int, render_rounds: int) -> None:
        self.lf = lf
        self.n = n_queries
        self.threads = min(2, os.cpu_count() or 1)
        self.rounds = render_rounds
        self.raw = RawSource.from_lightfield(lf)
        self.q = random_queries(lf, n_queries)
        self.raw_fm = raw_fancy_index_msps(lf, self.q)
        self.raw_loop = random_access_msps(self.raw, n_queries)
        self.raw_loop_mt = random_access_msps(self.raw, n_queries, self.threads)
        self.camera = bench_camera(lf)

    def row(self, src: Any, dataset: str, file: str, mode: str, psnr_db: float,
            ratio: float) -> dict[str, Any]:
        """Every speed of one loaded ``.lfz`` source, each beside its baseline."""
        ws = working_set_bytes(src)
        speeds = fetch_speeds(src, self.q)
        fm, fm_unchecked = speeds["checked"], speeds["unchecked"]
        ceiling = speeds["plain"]  # the bare gather; prefetched: the stricter one
        loop = random_access_msps(src, self.n)
        loop_mt = random_access_msps(src, self.n, self.threads)
        try:
            ms, raw_ms = render_pair_ms(src, self.raw, self.camera, self.rounds)
        except ImportError:  # no renderer
            ms = raw_ms = math.nan
        layout = getattr(src, "fetch_layout", "?")
        paper = layout in PAPER_LAYOUTS
        best = max(fm, fm_unchecked)
        ok = best >= PAPER_LINE_MSPS if paper else best >= CEILING_LINE * ceiling
        return {"dataset": dataset, "file": file, "mode": mode, "layout": layout,
                "paper_layout": paper, "psnr_db": psnr_db, "ratio": ratio,
                "fetch_many_msps": fm, "raw_fancy_index_msps": self.raw_fm,
                "fetch_many_unchecked_msps": fm_unchecked, "fetch_many_vs_raw": fm / self.raw_fm,
                "working_set_mb": ws / 1e6, "gather_ceiling_msps": ceiling,
                "fetch_many_vs_ceiling": best / ceiling,
                "gather_prefetched_msps": speeds["prefetched"],
                "fetch_many_vs_prefetched": best / speeds["prefetched"],
                "random_access_line": (f">= {PAPER_LINE_MSPS:g} M/s" if paper
                                       else f">= {CEILING_LINE:g} x ceiling"),
                "random_access_line_met": ok,
                "random_access_msps": loop, "raw_random_access_msps": self.raw_loop,
                "random_access_vs_raw": loop / self.raw_loop, "threads": self.threads,
                "random_access_msps_mt": loop_mt, "raw_random_access_msps_mt": self.raw_loop_mt,
                "render_ms": ms, "raw_render_ms": raw_ms, "render_vs_raw": ms / raw_ms,
                "render_rounds": self.rounds}
