"""Compression (issue 6): VQ + entropy coding, random access, container integrity."""

from __future__ import annotations

import contextlib
import importlib.util
import math
import sys
import zlib
from pathlib import Path
from typing import Any

import numba as nb
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from lightslab.compression import (
    CompressionSettings,
    LfzError,
    compress_lightfield,
    compress_to_ratio,
    decompress,
    index_bytes,
    load_lfz,
    mse,
    parse_header,
    parse_tile,
    psnr,
    read_lfz,
)
from lightslab.lightfield import GeometryError, LightField, LightSlab, Quad, VQSource, unpack_rgb
from lightslab.lightfield.sources import LANE_BIAS, MAX_STAGES, VQStage
from lightslab.lightfield.sources._lanes import unbias_lanes as _unbias_lanes

REPO = Path(__file__).resolve().parents[1]


def make_slab(nu: int, nv: int, ns: int, nt: int, name: str = "slab") -> LightSlab:
    tex = [[0, 0], [1, 0], [1, 1], [0, 1]]
    uv = Quad([[-1, -1, 1, 1], [1, -1, 1, 1], [1, 1, 1, 1], [-1, 1, 1, 1]], tex)
    st_ = Quad([[-1, -1, 0, 1], [1, -1, 0, 1], [1, 1, 0, 1], [-1, 1, 0, 1]], tex)
    return LightSlab(uv, st_, (nu, nv), (ns, nt), name=name)


def synthetic_lf(nv: int = 4, nu: int = 4, nt: int = 16, ns: int = 16, n_slabs: int = 1,
                 seed: int = 0) -> LightField:
    """Smooth colour ramps moving with a one-pixel disparity, plus a little noise."""
    rng = np.random.default_rng(seed)
    slabs, samples = [], []
    for k in range(n_slabs):
        r, c = np.mgrid[0:nt, 0:ns].astype(np.float64)
        a = np.empty((nv, nu, nt, ns, 3), np.uint8)
        for iv in range(nv):
            for iu in range(nu):
                x, y = c + iu, r + iv
                img = np.stack([
                    128 + 100 * np.sin(x / 3.0 + k),
                    128 + 100 * np.cos(y / 4.0),
                    128 + 60 * np.sin((x + y) / 5.0),
                ], -1) + rng.normal(0, 3, (nt, ns, 3))
                a[iv, iu] = np.clip(img, 0, 255).astype(np.uint8)
        slabs.append(make_slab(nu, nv, ns, nt, name=f"s{k}"))
        samples.append(a)
    return LightField(slabs, samples)


def load_benchmark() -> Any:
    spec = importlib.util.spec_from_file_location("bench_compression",
                                                  REPO / "benchmarks" / "compression.py")
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    sys.modules["bench_compression"] = mod
    spec.loader.exec_module(mod)
    return mod


FAST = CompressionSettings(codebook=32, codebook2=8, niter=4)


@nb.njit(cache=True)
def _fetch_loop(fetch: Any, src: Any, q: Any) -> Any:
    out = np.empty(q.shape[0], np.uint32)
    for i in range(q.shape[0]):
        out[i] = fetch(src, q[i, 0], q[i, 1], q[i, 2], q[i, 3], q[i, 4])
    return out


@nb.njit(cache=True)
def _fetch_loop64(fetch: Any, src: Any, q: Any) -> Any:
    out = np.empty(q.shape[0], np.uint64)
    for i in range(q.shape[0]):
        out[i] = fetch(src, q[i, 0], q[i, 1], q[i, 2], q[i, 3], q[i, 4])
    return out


# -- round trip and random access -------------------------------------------------------------
@pytest.mark.parametrize("mode", ["paper", "ordered", "ycc", "residual", "predictive"])
def test_round_trip_and_random_access(tmp_path: Path, mode: str) -> None:
    lf = synthetic_lf(nv=3, nu=5, nt=13, ns=11, n_slabs=2)  # odd sizes: padded tiles
    s = FAST.with_(mode=mode)
    res = compress_lightfield(lf, tmp_path / "a.lfz", s)
    back = decompress(tmp_path / "a.lfz")
    for k in range(2):
        assert back.samples[k].shape == lf.samples[k].shape
        assert np.array_equal(back.samples[k], res.source.decode_slab(k))
    # PSNR of the round trip, computed independently here, matches the library's figure
    d = np.concatenate([(a.astype(float) - b.astype(float)).ravel()
                        for a, b in zip(lf.samples, back.samples, strict=True)])
    p = 10 * math.log10(255**2 / np.mean(d**2))
    assert psnr(lf, back) == pytest.approx(p, abs=1e-9)
    assert p > 22.0  # a real codebook, not garbage
    # random access from a compiled loop equals the decompressed samples
    src = load_lfz(tmp_path / "a.lfz")
    rng = np.random.default_rng(1)
    n = 2000
    ks = rng.integers(0, 2, n)
    q = np.stack([ks, rng.integers(0, 3, n), rng.integers(0, 5, n), rng.integers(0, 13, n),
                  rng.integers(0, 11, n)], axis=1).astype(np.int64)
    want = np.stack([back.samples[int(k)][v, u, r, c] for k, v, u, r, c in q])
    got = unpack_rgb(_fetch_loop(src.packed_fetch, src.packed_src, q))
    # the renderer's form (lanes where the source says so) holds the same samples
    got_r = _fetch_loop64(src.numba_fetch, src.numba_src, q)
    if src.numba_fetch_lanes:
        got_r = (got_r & 0xFF) | ((got_r >> 8) & 0xFF00) | ((got_r >> 16) & 0xFF0000)
    assert np.array_equal(unpack_rgb(got_r.astype(np.uint32)), want)
    assert np.array_equal(got, want)


@pytest.mark.parametrize(("mode", "tile", "shear", "kind"), [
    ("ordered", (1, 3, 3, 2), None, "fetch_vq"),         # tables (non-power-of-two tiles)
    ("residual", (2, 1, 3, 2), None, "fetch_vq_multi"),  # tables, two stages
    ("paper", (2, 2, 2, 2), 1.0, "fetch_vq"),            # sheared tiles
    ("residual", (2, 2, 2, 2), 1.0, "fetch_vq_multi"),   # sheared, two stages
    ("ordered", (1, 2, 2, 2), None, "fetch_vq_pow2"),    # shifts and masks
    ("ordered", (1, 1, 2, 2), None, "fetch_vq_1122"),    # the paper's 2D tiles
    ("residual", (1, 2, 4, 2), None, "fetch_vq2_pow2"),
    ("paper", (2, 2, 2, 2), None, "fetch_vq_2222"),      # the paper's tiles
    ("residual", (2, 2, 2, 2), None, "fetch_vq_2222"),     # fused product codebook
])
def test_every_fetch_kind_matches_decode(tmp_path: Path, mode: str, tile: Any,
                                         shear: float | None, kind: str) -> None:
    lf = synthetic_lf(nv=3, nu=5, nt=13, ns=11)
    res = compress_lightfield(lf, tmp_path / "t.lfz", FAST.with_(mode=mode, tile=tile,
                                                                  shear=shear))
    src = load_lfz(res.path)
    assert src.numba_fetch.py_func.__name__ == kind
    # decode independently of the fetch: sum of codewords, untiled with numpy
    from lightslab.compression._tiles import crop_grid, tiles_to_grid

    total = np.zeros((3, 5, 13, 11, 3), np.int64)
    for j, stg in enumerate(src.stages):
        sr, sc = src.shifts(j, 0)
        g = stg.indices[0]
        grid = tiles_to_grid(stg.codebook[g.ravel()].astype(np.int64), stg.tile, g.shape)
        total += crop_grid(grid, (3, 5, 13, 11), sr, sc)
    want = np.clip(total, 0, 255).astype(np.uint8)
    assert np.array_equal(src.decode_slab(0), want)
    assert psnr(lf, src) > 20.0


def test_round_trip_psnr_equals_benchmark_figure(tmp_path: Path) -> None:
    bench = load_benchmark()
    lf = synthetic_lf()
    s = FAST.with_(mode="ordered")
    row = bench.run_mode(lf, s, tmp_path / "b.lfz", "synthetic")
    back = decompress(tmp_path / "b.lfz")
    assert row["psnr_db"] == pytest.approx(psnr(lf, back), abs=1e-9)
    assert row["ratio"] == pytest.approx(3 * lf.n_samples / (tmp_path / "b.lfz").stat().st_size)


def test_sheared_tiles_round_trip(tmp_path: Path) -> None:
    lf = synthetic_lf(nv=4, nu=4, nt=12, ns=12)
    res = compress_lightfield(lf, tmp_path / "s.lfz", FAST.with_(shear="auto", mode="residual"))
    assert res.source.shifts(0, 0)[1].max() > 0  # the ramps move: a shear was chosen
    back = decompress(tmp_path / "s.lfz")
    assert np.array_equal(back.samples[0], res.source.decode_slab(0))
    assert psnr(lf, back) > 25.0


def test_deterministic(tmp_path: Path) -> None:
    lf = synthetic_lf()
    compress_lightfield(lf, tmp_path / "1.lfz", FAST)
    compress_lightfield(lf, tmp_path / "2.lfz", FAST)
    assert (tmp_path / "1.lfz").read_bytes() == (tmp_path / "2.lfz").read_bytes()


# -- the paper's arithmetic -------------------------------------------------------------------
def test_paper_rate_arithmetic(tmp_path: Path) -> None:
    # section 4.1: 48-d tiles, 8 bits per element, 16384 codewords
    k_dim, l_bits, N = 48, 8, 16384
    assert k_dim * l_bits / math.log2(N) == pytest.approx(384 / 14)
    assert round(k_dim * l_bits / math.log2(N)) == 27
    assert index_bytes(N) == 2  # 14 bits padded to 2 bytes ...
    assert k_dim * l_bits / (8 * index_bytes(N)) == 24  # ... so 24:1
    # Table III: lion 402.7 MB raw, 2 bytes per 48-d tile -> 16.8 MB index array
    assert pytest.approx(16.8, abs=0.05) == 402.7 / 24
    assert [index_bytes(k) for k in (1, 2, 256, 257, 8192, 65536)] == [1, 1, 1, 2, 2, 2]
    # and the file really stores one 2-byte index per tile
    lf = synthetic_lf(nv=4, nu=4, nt=32, ns=32)
    src = compress_lightfield(
        lf, tmp_path / "p.lfz", FAST.with_(codebook=300, entropy="gzip")).source
    assert src.stages[0].indices[0].shape == (2, 2, 16, 16)
    assert src.stages[0].n_codewords == 300
    data = (tmp_path / "p.lfz").read_bytes()
    header, _ = parse_header(data)
    assert header.stages[0].index_bytes == 2
    assert header.entropy == "gzip"


def test_parse_tile() -> None:
    assert parse_tile("2x2x2x2") == (2, 2, 2, 2)
    assert parse_tile("1x1x2x2") == (1, 1, 2, 2)
    assert parse_tile("4x2x3x5") == (2, 4, 3, 5)  # U x V x T x S -> (V, U, T, S)
    with pytest.raises(ValueError, match="UxVxTxS"):
        parse_tile("2x2")


# -- hard cases ------------------------------------------------------------------------------
@pytest.mark.stability
def test_all_black_field(tmp_path: Path, record_error) -> None:
    """Bound: an all-black field compresses to one codeword and decodes exactly (MSE 0)."""
    lf = LightField([make_slab(4, 4, 8, 8)], [np.zeros((4, 4, 8, 8, 3), np.uint8)])
    res = compress_lightfield(lf, tmp_path / "k.lfz", FAST.with_(codebook=64))
    assert res.source.stages[0].n_codewords == 1  # every vector identical
    record_error("all-black field: decoded MSE", mse(lf, decompress(tmp_path / "k.lfz")), 0)


@pytest.mark.stability
def test_identical_vectors_with_kmeans_empty_clusters(tmp_path: Path, record_error) -> None:
    """Bound: two colours, a codebook of 16 (k-means left with empty clusters): exact (0)."""
    a = np.zeros((2, 2, 8, 8, 3), np.uint8)
    a[:, :, :, 4:] = 200
    lf = LightField([make_slab(2, 2, 8, 8)], [a])
    back = decompress(compress_lightfield(lf, tmp_path / "e.lfz", FAST.with_(codebook=16)).path)
    record_error("two colours, empty k-means clusters: max error",
                 np.abs(back.samples[0].astype(int) - a).max(), 0, "levels")


@pytest.mark.stability
def test_training_set_smaller_than_codebook(tmp_path: Path, record_error) -> None:
    """Bound: fewer training tiles (16) than codewords asked (256): every tile becomes a
    codeword and the field decodes exactly (0)."""
    lf = synthetic_lf(nv=2, nu=2, nt=8, ns=8)  # 16 tiles of 48-d; asks for 256 codewords
    res = compress_lightfield(lf, tmp_path / "t.lfz", FAST.with_(codebook=256,
                                                                 train_fraction=0.01))
    assert res.source.stages[0].n_codewords <= 16
    back = decompress(tmp_path / "t.lfz")
    record_error("training set smaller than the codebook: max error",
                 np.abs(back.samples[0].astype(int) - lf.samples[0]).max(), 0, "levels")


@pytest.mark.stability
def test_codebook_of_one(tmp_path: Path, record_error) -> None:
    """Bound: a codebook of one decodes every tile to that codeword (0 tiles differ) and the
    PSNR stays finite, between 5 and 20 dB."""
    lf = synthetic_lf()
    res = compress_lightfield(lf, tmp_path / "o.lfz", FAST.with_(codebook=1))
    assert res.source.stages[0].n_codewords == 1
    back = decompress(tmp_path / "o.lfz")
    cw = res.source.stages[0].codebook[0].reshape(2, 2, 2, 2, 3)
    # every tile decodes to the one codeword (the field's mean tile)
    tiles = back.samples[0].reshape(2, 2, 2, 2, 8, 2, 8, 2, 3).transpose(0, 2, 4, 6, 1, 3, 5,
                                                                             7, 8)
    record_error("codebook of one: tiles other than the codeword", (tiles != cw).any(axis=-1).sum(), 0,
                 "samples")
    assert 5.0 < psnr(lf, back) < 20.0


@pytest.mark.stability
def test_odd_sizes_edge_padding(tmp_path: Path, record_error) -> None:
    """Bound: odd sizes pad to whole 2x2x4x4 tiles and decode to the original shape; with
    64 codewords for 36 tiles the field is exact (0)."""
    lf = synthetic_lf(nv=3, nu=3, nt=7, ns=9)
    s = FAST.with_(tile=(2, 2, 4, 4), codebook=64)
    res = compress_lightfield(lf, tmp_path / "odd.lfz", s)
    assert res.source.stages[0].indices[0].shape == (2, 2, 2, 3)
    back = decompress(tmp_path / "odd.lfz")
    assert back.samples[0].shape == (3, 3, 7, 9, 3)
    record_error("odd sizes, edge padding: max error",
                 np.abs(back.samples[0].astype(int) - lf.samples[0]).max(), 0, "levels")


def test_65536_codewords(tmp_path: Path) -> None:
    # 1x1x1x1 tiles over a 256 x 256 view of all-distinct colours: 65,536 codewords,
    # indices use the full 16-bit range, and the field is reproduced exactly.
    i = np.arange(65536)
    img = np.stack([i % 256, i // 256, (i * 7) % 256], -1).astype(np.uint8).reshape(256, 256, 3)
    lf = LightField([make_slab(1, 1, 256, 256)], [img[None, None]])
    s = CompressionSettings(tile=(1, 1, 1, 1), codebook=65536, niter=1)
    res = compress_lightfield(lf, tmp_path / "big.lfz", s)
    st_ = res.source.stages[0]
    assert st_.n_codewords == 65536 and int(st_.indices[0].max()) == 65535
    assert np.array_equal(decompress(tmp_path / "big.lfz").samples[0], lf.samples[0])


def test_bad_settings() -> None:
    with pytest.raises(ValueError, match="codebook"):
        CompressionSettings(codebook=65537)
    with pytest.raises(ValueError, match="mode"):
        CompressionSettings(mode="jpeg")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="train_fraction"):
        CompressionSettings(train_fraction=0.0)


# -- target ratio ----------------------------------------------------------------------------
@pytest.mark.parametrize("entropy", ["gzip", "xz", "ppmd"])
def test_entropy_coders_decode_identically(tmp_path: Path, entropy: str) -> None:
    lf = synthetic_lf(nv=4, nu=4, nt=32, ns=32)
    ref = compress_lightfield(lf, tmp_path / "z.lfz", FAST.with_(mode="ordered"))
    res = compress_lightfield(lf, tmp_path / "e.lfz", FAST.with_(mode="ordered", entropy=entropy))
    assert read_lfz(res.path)[1].entropy == entropy
    assert np.array_equal(decompress(res.path).samples[0], decompress(ref.path).samples[0])
    data = res.path.read_bytes()
    for pos in (len(data) // 2, len(data) - 20):  # inside the index sections
        bad = bytearray(data)
        bad[pos] ^= 0x01
        (tmp_path / "bad.lfz").write_bytes(bytes(bad))
        with pytest.raises(LfzError):
            load_lfz(tmp_path / "bad.lfz")


def test_ppmd_keeps_the_shortest_model_order() -> None:
    import pyppmd

    from lightslab.compression._container import PPMD_MEM, PPMD_ORDERS, _compress, _decompress

    rng = np.random.default_rng(0)
    raw = np.repeat(rng.integers(0, 40, 5000), 3).astype(np.uint8).tobytes()
    sizes = {o: len(pyppmd.compress(raw, max_order=o, mem_size=PPMD_MEM)) for o in PPMD_ORDERS}
    out = _compress(raw, "ppmd", 19)
    assert len(out) == 1 + min(sizes.values())
    assert sizes[out[0]] == min(sizes.values())
    assert _decompress(out, "ppmd", len(raw)) == raw


def test_target_ratio_picks_best_reaching(tmp_path: Path) -> None:
    """``compress_to_ratio``: the rate-controlled search (tests/test_ratecontrol.py) with
    every trial as a dict; the best PSNR among the files reaching the ratio."""
    lf = synthetic_lf(nv=4, nu=4, nt=32, ns=32)
    cands = [FAST.with_(mode="ordered", codebook=k) for k in (8, 64)]
    res, tried = compress_to_ratio(lf, tmp_path / "r.lfz", 3.0, FAST, candidates=cands,
                                   budget_s=30)
    assert res.ratio >= 3.0
    ok = [t for t in tried if t["ratio"] >= 3.0]
    assert psnr(lf, res.source) == pytest.approx(max(t["psnr_db"] for t in ok), abs=1e-9)
    assert [t["chosen"] for t in tried].count(True) == 1
    assert (tmp_path / "r.lfz").stat().st_size == res.file_bytes
    assert load_lfz(tmp_path / "r.lfz").stages[0].n_codewords == res.settings.codebook
    with pytest.raises(ValueError, match=r"no setting reaches 1e\+06:1.*at most"):
        compress_to_ratio(lf, tmp_path / "x.lfz", 1e6, FAST, candidates=cands[:1])
    # within the header bound but beyond every candidate: refused after the search
    with pytest.raises(ValueError, match="no mode reaches"):
        compress_to_ratio(lf, tmp_path / "x.lfz", 100.0, FAST, candidates=cands[:1],
                          budget_s=10)
    assert not (tmp_path / "x.lfz").exists()


# -- corrupted files ---------------------------------------------------------------------------
@pytest.fixture(scope="module")
def lfz_bytes(tmp_path_factory: pytest.TempPathFactory) -> bytes:
    p = tmp_path_factory.mktemp("lfz") / "c.lfz"
    compress_lightfield(synthetic_lf(n_slabs=2), p, FAST.with_(mode="residual"))
    return p.read_bytes()


def test_truncated_refused(tmp_path: Path, lfz_bytes: bytes) -> None:
    p = tmp_path / "t.lfz"
    for n in sorted({0, 3, 10, 17, 100, len(lfz_bytes) // 2, len(lfz_bytes) - 13,
                     len(lfz_bytes) - 1}):
        p.write_bytes(lfz_bytes[:n])
        with pytest.raises(LfzError, match=r"t\.lfz"):
            load_lfz(p)


def test_bit_flips_refused(tmp_path: Path, lfz_bytes: bytes) -> None:
    p = tmp_path / "f.lfz"
    rng = np.random.default_rng(0)
    positions = np.unique(np.concatenate([np.arange(0, 40), rng.integers(0, len(lfz_bytes),
                                                                         150)]))
    for pos in positions:
        b = bytearray(lfz_bytes)
        b[pos] ^= 1 << int(rng.integers(0, 8))
        p.write_bytes(bytes(b))
        with pytest.raises(LfzError):
            load_lfz(p)


def test_appended_bytes_refused(tmp_path: Path, lfz_bytes: bytes) -> None:
    p = tmp_path / "x.lfz"
    p.write_bytes(lfz_bytes + b"\0")
    with pytest.raises(LfzError, match="truncated or extended"):
        load_lfz(p)


def test_good_file_loads(lfz_bytes: bytes, tmp_path: Path) -> None:
    p = tmp_path / "g.lfz"
    p.write_bytes(lfz_bytes)
    src = load_lfz(p)
    assert isinstance(src, VQSource) and len(src.stages) == 2


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.binary(max_size=400))
def test_fuzz_header_random_bytes(data: bytes) -> None:
    with pytest.raises(LfzError):
        parse_header(data)


def _with_header(lfz: bytes, hbytes: bytes) -> bytes:
    import struct

    return struct.pack("<4sHHII", b"LFZ\x1a", 1, 0, len(hbytes), zlib.crc32(hbytes)) + hbytes


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow,
                                                                  HealthCheck.function_scoped_fixture])
@given(st.data())
def test_fuzz_header_mutated_json(lfz_bytes: bytes, data: st.DataObject) -> None:
    """Mutations of a valid header (with a correct crc) parse or fail with LfzError only."""
    import struct

    hlen = struct.unpack_from("<I", lfz_bytes, 8)[0]
    header = bytearray(lfz_bytes[16 : 16 + hlen])
    for _ in range(data.draw(st.integers(1, 4))):
        op = data.draw(st.sampled_from(["flip", "cut", "insert"]))
        i = data.draw(st.integers(0, max(0, len(header) - 1)))
        if op == "flip" and header:
            header[i] = data.draw(st.integers(0, 255))
        elif op == "cut":
            del header[i : i + data.draw(st.integers(1, 20))]
        else:
            header[i:i] = data.draw(st.binary(min_size=1, max_size=8))
    with contextlib.suppress(LfzError):
        parse_header(_with_header(lfz_bytes, bytes(header)))


# -- scale-out ------------------------------------------------------------------------------
def test_dask_local_cluster_byte_identical(tmp_path: Path) -> None:
    from distributed import Client, LocalCluster

    lf = synthetic_lf(nv=4, nu=4, nt=32, ns=32, n_slabs=2)
    s = FAST.with_(mode="residual", chunk_tiles=200)  # several chunks per slab
    compress_lightfield(lf, tmp_path / "local.lfz", s)
    with LocalCluster(n_workers=1, threads_per_worker=2, processes=False,
                      dashboard_address=":0") as cluster, Client(cluster) as client:
        compress_lightfield(lf, tmp_path / "dask.lfz", s, scheduler=client)
    assert (tmp_path / "local.lfz").read_bytes() == (tmp_path / "dask.lfz").read_bytes()


@nb.njit  # no disk cache: it inlines the clamp, whose edits a cached copy would miss
def _unbias_many(acc: Any, n_stages: int) -> Any:
    out = np.empty(acc.size, np.uint64)
    for i in range(acc.size):
        out[i] = _unbias_lanes(acc[i], n_stages)
    return out


@pytest.mark.parametrize("n_stages", [1, 2, 3, MAX_STAGES])
@pytest.mark.stability
def test_lane_clamp_is_exact_over_its_whole_range(n_stages: int, record_error) -> None:
    """The branch-free clamp equals ``min(max(lane - bias, 0), 255)`` per lane, for every
    lane sum ``n_stages`` stages plus a prediction can reach, with unlike neighbours (a
    carry or borrow between lanes would show)."""
    top = n_stages * (2 * LANE_BIAS - 1) + 255
    v = np.arange(top + 1, dtype=np.int64)
    rng = np.random.default_rng(n_stages)
    lanes = np.stack([v, rng.permutation(v), v[::-1]], axis=1)
    acc = lanes[:, 0] | (lanes[:, 1] << 16) | (lanes[:, 2] << 32)
    want = np.clip(lanes - n_stages * LANE_BIAS, 0, 255).astype(np.uint64)
    got = _unbias_many(acc, n_stages)
    lanes_got = np.stack([got & np.uint64(0xFFFF), (got >> np.uint64(16)) & np.uint64(0xFFFF),
                          got >> np.uint64(32)], axis=1).astype(np.int64)
    record_error(f"lane clamp, {n_stages} stage(s), every lane sum",
                 np.abs(lanes_got - want.astype(np.int64)).max(), 0, "levels")


def test_too_many_stages_refused() -> None:
    slab = make_slab(2, 2, 2, 2)
    stage = VQStage((2, 2, 2, 2), np.zeros((1, 16, 3), np.int16), [np.zeros((1, 1, 1, 1), np.uint16)])
    with pytest.raises(GeometryError, match="stages"):
        VQSource([slab], [stage] * (MAX_STAGES + 1))


@pytest.mark.parametrize("tile", [(2, 2, 2, 2), (1, 1, 2, 2), (1, 2, 2, 2)])
def test_fetch_many_refuses_samples_outside_the_slab(tmp_path: Path, tile: Any) -> None:
    lf = synthetic_lf(nv=3, nu=5, nt=13, ns=11, n_slabs=2)
    src = load_lfz(compress_lightfield(lf, tmp_path / "t.lfz", FAST.with_(tile=tile)).path)
    good = np.array([[0, 2, 4, 12, 10], [1, 0, 0, 0, 0]])
    np.testing.assert_array_equal(src.fetch_many(good), src.fetch_many(good[::-1])[::-1])
    q = np.stack([rng_q := np.random.default_rng(1).integers(0, 2, 5000)] + [
        np.random.default_rng(j).integers(0, n, 5000) for j, n in enumerate((3, 5, 13, 11))], 1)
    want = unpack_rgb(src.fetch_many(q))
    dec = [src.decode_slab(k) for k in range(2)]
    np.testing.assert_array_equal(want, np.stack([dec[k][v, u, r, c] for k, v, u, r, c in q]))
    np.testing.assert_array_equal(src.fetch_many(q, check=False), src.fetch_many(q))
    assert rng_q.any() and not rng_q.all()
    far = q.copy()
    far[4500, 3] = 13  # one row past the end, deep in a later chunk
    with pytest.raises(IndexError, match="sample row 4500,"):
        src.fetch_many(far)
    for bad in ([2, 0, 0, 0, 0], [0, 3, 0, 0, 0], [0, 0, 5, 0, 0], [0, 0, 0, 13, 0],
                [0, 0, 0, 0, 11], [0, -1, 0, 0, 0], [-1, 0, 0, 0, 0]):
        with pytest.raises(IndexError, match="outside its slab"):
            src.fetch_many(np.array([[0, 0, 0, 0, 0], bad]))
    with pytest.raises(IndexError, match=r"\(N, 5\)"):
        src.fetch_many(np.zeros((4, 4), np.int64))
    with pytest.raises(IndexError, match=r"\(N, 5\)"):
        src.fetch_many(np.zeros((4, 5), np.float64))


@pytest.mark.parametrize("tile", [(2, 2, 2, 2), (1, 1, 2, 2)])
def test_fetch_many_power_of_two_strides_equal_decode(tmp_path: Path, tile: Any) -> None:
    """Power-of-two grids take the shift path of the batch fetch: same samples as decoding."""
    lf = synthetic_lf(nv=4, nu=4, nt=16, ns=32, n_slabs=2)
    src = load_lfz(compress_lightfield(lf, tmp_path / "t.lfz", FAST.with_(tile=tile)).path)
    rng = np.random.default_rng(3)
    q = np.stack([rng.integers(0, n, 4000) for n in (2, 4, 4, 16, 32)], axis=1)
    dec = [src.decode_slab(k) for k in range(2)]
    np.testing.assert_array_equal(unpack_rgb(src.fetch_many(q)),
                                  np.stack([dec[k][v, u, r, c] for k, v, u, r, c in q]))
    q[1234, 4] = 32
    with pytest.raises(IndexError, match="sample row 1234,"):
        src.fetch_many(q)
