"""Predictive VQ: disparity-compensated reference views plus a VQ residual, O(1) fetch."""

from __future__ import annotations

import json
import struct
import zlib
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from test_compression import FAST, _fetch_loop, make_slab, synthetic_lf

from lightslab.compression import (
    CompressionSettings,
    LfzError,
    compress_lightfield,
    decompress,
    load_lfz,
    psnr,
)
from lightslab.compression._predict import ref_positions
from lightslab.lightfield import LightField, unpack_rgb

PRED = FAST.with_(mode="predictive", ref_quality=101)  # lossless references


def shifted_field(d_px: float, nv: int = 4, nu: int = 4, n: int = 32,
                  seed: int = 0) -> LightField:
    """Views of one textured plane at disparity ``d_px`` st px per uv step, moving the
    way :meth:`LightSlab.disparity_signs` says a point beyond the st plane moves."""
    slab = make_slab(nu, nv, n, n)
    g_col, g_row = slab.disparity_signs()
    rng = np.random.default_rng(seed)
    pad = int(abs(d_px) * max(nv, nu)) + 2
    big = rng.integers(0, 256, (n + 2 * pad, n + 2 * pad, 3)).astype(np.float32)
    import cv2

    big = cv2.GaussianBlur(big, (0, 0), 1.2)
    a = np.empty((nv, nu, n, n, 3), np.uint8)
    for iv in range(nv):
        for iu in range(nu):
            dy, dx = round(g_row * d_px * iv), round(g_col * d_px * iu)
            a[iv, iu] = np.clip(big[pad - dy : pad - dy + n, pad - dx : pad - dx + n], 0, 255)
    return LightField([slab], [a])


def numpy_prediction(src: Any, k: int) -> np.ndarray:
    """The module docstring's prediction, written out with numpy (float bilinear)."""
    pv = src.prediction
    slab = src.slabs[k]
    nv, nu, nt, ns = slab.shape
    g_col, g_row = (int(g) for g in slab.disparity_signs())
    out = np.zeros((nv, nu, nt, ns, 3), np.int64)
    rows, cols = np.mgrid[0:nt, 0:ns]
    for iv in range(nv):
        for iu in range(nu):
            e = pv.entries[k][iv // pv.block_uv, iu // pv.block_uv][rows // pv.block_st,
                                                                   cols // pv.block_st]
            r, di = (e >> 8).astype(int), (e & 0xFF).astype(int) - pv.d_zero
            rv, ru = pv.ref_uv[k][r, 0], pv.ref_uv[k][r, 1]
            h, st = pv.phase_step // 2, pv.phase_step  # shifts rounded to the phase grid
            y = rows * 4 - (g_row * di * (iv - rv) + h) // st * st
            x = cols * 4 - (g_col * di * (iu - ru) + h) // st * st
            y0, x0, fy, fx = y >> 2, x >> 2, y & 3, x & 3
            ref = pv.refs[k].astype(np.int64)

            def at(yy: Any, xx: Any, r: Any = r, ref: Any = ref) -> Any:
                return ref[r, np.clip(yy, 0, nt - 1), np.clip(xx, 0, ns - 1)]

            acc = ((4 - fy) * (4 - fx))[..., None] * at(y0, x0) + ((4 - fy) * fx)[..., None] * at(
                y0, x0 + 1) + (fy * (4 - fx))[..., None] * at(y0 + 1, x0) + (fy * fx)[
                ..., None] * at(y0 + 1, x0 + 1)
            out[iv, iu] = (acc + 8) >> 4
    return out


@pytest.mark.parametrize(("tile", "kind", "max_d"), [
    ((2, 2, 2, 2), "fetch_vqpc22", 8.0),  # warped prediction in cells (test_compression_warp)
    ((1, 3, 3, 2), "fetch_vqp", 8.0),
    ((2, 2, 2, 2), "fetch_vqpc22", 31.75),  # the largest range: shifts far off the image
])
def test_predictive_decode_matches_model(tmp_path: Path, tile: Any, kind: str,
                                         max_d: float) -> None:
    lf = synthetic_lf(nv=5, nu=6, nt=13, ns=11, n_slabs=2)  # odd sizes: clamped edges
    s = PRED.with_(tile=tile, ref_spacing=4, pred_block=4, pred_block_uv=2, max_disparity=max_d)
    res = compress_lightfield(lf, tmp_path / "p.lfz", s)
    src = load_lfz(res.path)
    assert src.packed_fetch.py_func.__name__ == kind
    assert src.prediction is not None
    from lightslab.compression._tiles import crop_grid, tiles_to_grid

    for k in range(2):
        total = numpy_prediction(src, k)
        for j, stg in enumerate(src.stages):
            g = stg.indices[k]
            grid = tiles_to_grid(stg.codebook[g.ravel()].astype(np.int64), stg.tile, g.shape)
            total += crop_grid(grid, src.slabs[k].shape, *src.shifts(j, k))
        want = np.clip(total, 0, 255).astype(np.uint8)
        assert np.array_equal(src.decode_slab(k), want)
        assert np.array_equal(res.source.decode_slab(k), want)
    # random access equals the full decode
    rng = np.random.default_rng(3)
    q = np.stack([rng.integers(0, 2, 3000), rng.integers(0, 5, 3000), rng.integers(0, 6, 3000),
                  rng.integers(0, 13, 3000), rng.integers(0, 11, 3000)], 1).astype(np.int64)
    back = decompress(res.path)
    want_q = np.stack([back.samples[int(k)][v, u, r, c] for k, v, u, r, c in q])
    assert np.array_equal(unpack_rgb(_fetch_loop(src.packed_fetch, src.packed_src, q)), want_q)
    assert psnr(lf, back) == pytest.approx(res.psnr_db, abs=1e-9)


@pytest.mark.parametrize("d_px", [1.0, -2.0, 3.0])  # whole pixels: exact test data
def test_disparity_search_finds_the_plane(tmp_path: Path, d_px: float) -> None:
    lf = shifted_field(d_px)
    s = PRED.with_(ref_spacing=4, pred_block=8, pred_block_uv=2, max_disparity=3.0)
    res = compress_lightfield(lf, tmp_path / "d.lfz", s)
    pv = res.source.prediction
    assert pv is not None
    di = (pv.entries[0].astype(int) & 0xFF) - pv.d_zero
    # interior st blocks (away from the clamped image edge) all pick the true disparity
    inner = di[:, :, 1:-1, 1:-1]
    assert np.mean(inner == round(4 * d_px)) > 0.9, np.unique(inner, return_counts=True)
    # and the prediction alone is near exact there
    pred = numpy_prediction(res.source, 0)
    err = (pred - lf.samples[0].astype(np.int64))[:, :, 8:-8, 8:-8]
    assert np.abs(err).mean() < 2.0


def test_prediction_beats_plain_vq_at_same_codebook(tmp_path: Path) -> None:
    lf = shifted_field(1.5, nv=8, nu=8, n=48)
    plain = compress_lightfield(lf, tmp_path / "o.lfz", FAST.with_(mode="ordered", codebook=32))
    pred = compress_lightfield(lf, tmp_path / "p.lfz", PRED.with_(codebook=32, ref_quality=90))
    assert pred.psnr_db > plain.psnr_db + 3.0


def test_reference_positions() -> None:
    assert ref_positions(16, 8).tolist() == [4, 12]
    assert ref_positions(17, 8).tolist() == [4, 12]
    assert ref_positions(3, 8).tolist() == [1]
    assert ref_positions(4, 8).tolist() == [2]
    assert ref_positions(1, 8).tolist() == [0]
    assert ref_positions(5, 1).tolist() == [0, 1, 2, 3, 4]


@pytest.mark.parametrize("case", ["black", "single_view", "every_view_a_ref", "one_codeword"])
def test_predictive_hard_cases(tmp_path: Path, case: str) -> None:
    if case == "black":
        lf = LightField([make_slab(4, 4, 8, 8)], [np.zeros((4, 4, 8, 8, 3), np.uint8)])
        s = PRED
    elif case == "single_view":
        lf = synthetic_lf(nv=1, nu=1, nt=9, ns=7)
        s = PRED
    elif case == "every_view_a_ref":
        lf = synthetic_lf(nv=2, nu=3, nt=8, ns=8)
        s = PRED.with_(ref_spacing=1)
    else:  # one codeword: the prediction alone, plus the mean residual
        lf = shifted_field(1.0, nv=4, nu=4, n=16)
        s = PRED.with_(codebook=1)
    res = compress_lightfield(lf, tmp_path / "h.lfz", s)
    back = decompress(res.path)
    p = psnr(lf, back)
    assert np.isfinite(res.psnr_db) or res.psnr_db == float("inf")
    if case in ("black", "single_view", "every_view_a_ref"):
        assert p == float("inf")  # lossless references predict exactly; residual zero
    else:
        assert res.source.stages[0].n_codewords == 1
        assert p > 30.0


def _header(data: bytes) -> tuple[dict[str, Any], int]:
    hlen = struct.unpack_from("<I", data, 8)[0]
    return json.loads(data[16 : 16 + hlen]), hlen


def _rewrite_header(data: bytes, header: dict[str, Any]) -> bytes:
    _, hlen = _header(data)
    hb = json.dumps(header).encode()
    pre = data[:8] + struct.pack("<II", len(hb), zlib.crc32(hb))
    body = pre + hb + data[16 + hlen : -12]
    return body + b"LFZE" + struct.pack("<Q", len(body) + 12)


def test_corrupt_predictive_files_refused(tmp_path: Path) -> None:
    lf = synthetic_lf(nv=4, nu=4, nt=16, ns=16)
    res = compress_lightfield(lf, tmp_path / "c.lfz", PRED.with_(ref_quality=80))
    data = res.path.read_bytes()
    header, _ = _header(data)
    assert header["prediction"]["ref_codec"] == "webp"
    # a reference that decodes differently than recorded (e.g. another WebP decoder)
    h2 = json.loads(json.dumps(header))
    h2["prediction"]["ref_crc"][0][0] ^= 1
    (tmp_path / "crc.lfz").write_bytes(_rewrite_header(data, h2))
    with pytest.raises(LfzError, match="decodes differently"):
        load_lfz(tmp_path / "crc.lfz")
    # reference tables that do not match the slabs
    h3 = json.loads(json.dumps(header))
    h3["prediction"]["ref_uv"][0].append([0, 0])
    (tmp_path / "tab.lfz").write_bytes(_rewrite_header(data, h3))
    with pytest.raises(LfzError, match="inconsistent reference tables"):
        load_lfz(tmp_path / "tab.lfz")
    # a flipped bit anywhere in the prediction sections (the file's tail) is refused
    tail = len(data) - 12
    for pos in np.linspace(tail - 600, tail - 1, 25).astype(int):
        bad = bytearray(data)
        bad[pos] ^= 0x10
        (tmp_path / "b.lfz").write_bytes(bytes(bad))
        with pytest.raises(LfzError):
            load_lfz(tmp_path / "b.lfz")


def test_rate_aware_encoding_shrinks_file(tmp_path: Path) -> None:
    lf = shifted_field(1.0, nv=8, nu=8, n=48)
    base = PRED.with_(codebook=128, ref_quality=90)
    r0 = compress_lightfield(lf, tmp_path / "0.lfz", base)
    r1 = compress_lightfield(lf, tmp_path / "1.lfz", base.with_(rd_lambda=2000.0))
    assert r1.file_bytes < r0.file_bytes
    assert r1.psnr_db < r0.psnr_db + 1e-9  # the rate is paid for in error, never free
    assert r1.psnr_db > r0.psnr_db - 6.0
    # and a plain (non-predictive) mode takes it too
    p0 = compress_lightfield(lf, tmp_path / "p0.lfz", FAST.with_(mode="ordered", codebook=128))
    p1 = compress_lightfield(lf, tmp_path / "p1.lfz",
                             FAST.with_(mode="ordered", codebook=128, rd_lambda=2000.0))
    assert p1.file_bytes < p0.file_bytes


def test_too_many_references_refused(tmp_path: Path) -> None:
    lf = LightField([make_slab(17, 16, 4, 4)], [np.zeros((16, 17, 4, 4, 3), np.uint8)])
    with pytest.raises(ValueError, match="at most 255 fit"):
        compress_lightfield(lf, tmp_path / "r.lfz", PRED.with_(ref_spacing=1))
    assert not (tmp_path / "r.lfz").exists()


def test_predictive_settings_refused() -> None:
    for kw in ({"ref_spacing": 0}, {"ref_quality": 102}, {"ref_quality": 0}, {"pred_block": 3},
               {"pred_block_uv": 0}, {"max_disparity": -1.0}, {"rd_lambda": -1.0},
               {"mode": "predictive", "shear": 1.0}):
        with pytest.raises(ValueError):
            CompressionSettings(**kw)  # type: ignore[arg-type]


def test_predictive_deterministic_and_dask_identical(tmp_path: Path) -> None:
    from distributed import Client, LocalCluster

    lf = synthetic_lf(nv=4, nu=4, nt=32, ns=32, n_slabs=2)
    s = PRED.with_(ref_quality=85, chunk_tiles=200, rd_lambda=500.0)
    compress_lightfield(lf, tmp_path / "a.lfz", s)
    compress_lightfield(lf, tmp_path / "b.lfz", s)
    assert (tmp_path / "a.lfz").read_bytes() == (tmp_path / "b.lfz").read_bytes()
    with LocalCluster(n_workers=1, threads_per_worker=2, processes=False,
                      dashboard_address=":0") as cluster, Client(cluster) as client:
        compress_lightfield(lf, tmp_path / "d.lfz", s, scheduler=client)
    assert (tmp_path / "a.lfz").read_bytes() == (tmp_path / "d.lfz").read_bytes()
