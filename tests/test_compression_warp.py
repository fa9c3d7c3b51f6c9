"""The warped prediction (prefiltered phase images + block pointers) and the ``warp`` mode.

The warped form is a decoder-side rewrite of the four-tap prediction: both must give the
same value for every sample, at every phase step, including shifts far off the image.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest
from test_compression import make_slab, synthetic_lf
from test_compression_predictive import (
    PRED,
    _header,
    _rewrite_header,
    numpy_prediction,
    shifted_field,
)

from lightslab.compression import (
    CompressionSettings,
    LfzError,
    compress_lightfield,
    load_lfz,
    psnr,
)
from lightslab.compression._tiles import crop_grid, tiles_to_grid
from lightslab.lightfield import unpack_rgb
from lightslab.lightfield.sources import _cells, _predictive, _vq
from lightslab.lightfield.sources._prediction import ViewPrediction, shift_tables, warp_lanes


def _load(path: Path, monkeypatch: Any, form: str) -> Any:
    """``path`` read in one decoder form: ``cells`` (the default where it fits), ``warped``
    (the phase images and block pointers, cells refused) or ``taps`` (the four-tap model,
    the warped form refused)."""
    with monkeypatch.context() as m:
        m.setattr(_vq, "WARP_BYTES_PER_SAMPLE", 0 if form == "taps" else 1 << 40)
        m.setattr(_vq, "WARP_MIN_BUDGET", 0)
        if form == "warped":
            m.setattr(_vq.VQSource, "_cell_parts", lambda self, warp: None)
        src = load_lfz(path)
        src.packed_fetch  # noqa: B018 - builds the numba form under the patched limit
    return src


def _model(src: Any, k: int) -> np.ndarray:
    """Prediction (numpy, float-free) plus every stage's codewords, clamped."""
    total = numpy_prediction(src, k)
    for j, stg in enumerate(src.stages):
        g = stg.indices[k]
        grid = tiles_to_grid(stg.codebook[g.ravel()].astype(np.int64), stg.tile, g.shape)
        total += crop_grid(grid, src.slabs[k].shape, *src.shifts(j, k))
    return np.clip(total, 0, 255).astype(np.uint8)


def _queries(src: Any, n: int, seed: int = 5) -> np.ndarray:
    rng = np.random.default_rng(seed)
    dims = np.array([s.shape for s in src.slabs])
    k = rng.integers(0, len(dims), n)
    return np.stack([k] + [(rng.random(n) * dims[k, j]).astype(np.int64) for j in range(4)], 1)


FORMS = ("cells", "warped", "taps")


@pytest.mark.parametrize(("mode", "tile", "phase_step", "max_d", "kinds"), [
    ("predictive", (2, 2, 2, 2), 1, 8.0, ("fetch_vqpc22", "fetch_vqpw2222", "fetch_vqp1_pow2")),
    ("predictive", (2, 2, 2, 2), 2, 31.75,  # far shifts
     ("fetch_vqpc22", "fetch_vqpw2222", "fetch_vqp1_pow2")),
    ("predictive", (4, 4, 2, 2), 1, 4.0, ("fetch_vqpc22", "fetch_vqpw", "fetch_vqp1_pow2")),
    ("predictive", (1, 2, 4, 2), 4, 3.0, ("fetch_vqpc", "fetch_vqpw", "fetch_vqp1_pow2")),
    ("predictive", (4, 2, 1, 8), 2, 2.0, ("fetch_vqpc", "fetch_vqpw", "fetch_vqp1_pow2")),
    ("predictive", (1, 3, 3, 2), 2, 3.0, ("fetch_vqp",) * 3),  # tables: no warped form
    ("warp", (2, 2, 2, 2), None, 8.0, ("fetch_pw", "fetch_pw", "fetch_vqp1_pow2")),
    ("warp", (1, 3, 3, 2), 1, 2.0, ("fetch_pw", "fetch_pw", "fetch_vqp")),  # zero stage skipped
])
def test_warped_form_equals_four_tap_model(tmp_path: Path, monkeypatch: Any, mode: str,
                                          tile: Any, phase_step: int | None, max_d: float,
                                          kinds: tuple[str, str, str]) -> None:
    lf = synthetic_lf(nv=5, nu=6, nt=13, ns=11, n_slabs=2)  # odd sizes: clamped edges
    s = PRED.with_(mode=mode, tile=tile, ref_spacing=4, pred_block=4, pred_block_uv=2,
                   max_disparity=max_d, phase_step=phase_step)
    res = compress_lightfield(lf, tmp_path / "w.lfz", s)
    srcs = [_load(res.path, monkeypatch, f) for f in FORMS]
    assert tuple(x.packed_fetch.py_func.__name__ for x in srcs) == kinds
    assert srcs[0].prediction.phase_step == s.phase
    q = _queries(srcs[0], 20_000)
    for k in range(2):
        want = _model(srcs[0], k)
        for src in srcs:
            assert np.array_equal(src.decode_slab(k), want)
    got = unpack_rgb(srcs[0].fetch_many(q))
    for src in srcs[1:]:
        assert np.array_equal(got, unpack_rgb(src.fetch_many(q)))
    assert np.array_equal(got[:50], np.stack([_model(srcs[0], int(r[0]))[tuple(r[1:])]
                                              for r in q[:50]]))
    for src in srcs[:2]:  # random access still refuses outsiders, naming the first
        bad = q[:10].copy()
        bad[3, 4] = 11
        bad[7, 1] = -1
        with pytest.raises(IndexError, match="row 3"):
            src.fetch_many(bad)
    warped = srcs[0]
    if mode == "warp":
        (stage,) = warped.stages
        assert stage.n_codewords == 1 and not stage.codebook.any()


@pytest.mark.parametrize("step", [1, 2, 4])
def test_phase_step_rounds_shifts_to_its_grid(step: int) -> None:
    ref_uv = np.array([[1, 2], [3, 0]], np.int64)
    rows, cols = shift_tables(33, ref_uv, 5, 6, -1.0, 1.0, step)
    exact_r, exact_c = shift_tables(33, ref_uv, 5, 6, -1.0, 1.0, 1)
    for got, exact in ((rows, exact_r), (cols, exact_c)):
        assert (got % step == 0).all()
        assert (np.abs(got - exact) <= step // 2).all()
        assert np.array_equal(got, (exact + step // 2) // step * step)  # ties round up


def test_warp_mode_is_the_prediction_alone(tmp_path: Path) -> None:
    lf = shifted_field(1.0, nv=8, nu=8, n=48)  # one plane at a whole-pixel disparity
    s = PRED.with_(ref_quality=95, ref_spacing=4)
    w = compress_lightfield(lf, tmp_path / "w.lfz", s.with_(mode="warp"))
    p = compress_lightfield(lf, tmp_path / "p.lfz", s.with_(phase_step=2))
    assert w.source.prediction.phase_step == 2  # warp's automatic phase step
    assert w.file_bytes < p.file_bytes  # no residual indices or codebook
    src = load_lfz(w.path)
    assert src.packed_fetch.py_func.__name__ == "fetch_pw"
    assert w.psnr_db == pytest.approx(psnr(lf, src), abs=1e-9)
    assert w.psnr_db > 28.0
    assert np.array_equal(src.decode_slab(0), np.clip(numpy_prediction(src, 0), 0, 255))


def test_warped_memory_is_what_is_allocated_and_bounded(tmp_path: Path,
                                                        monkeypatch: Any) -> None:
    lf = synthetic_lf(nv=4, nu=4, nt=32, ns=32, n_slabs=2)
    res = compress_lightfield(lf, tmp_path / "w.lfz", PRED.with_(mode="warp", max_disparity=1.0))
    src = load_lfz(res.path)
    pv = src.prediction
    parts = pv.warp_parts(src.slabs)
    assert parts is not None
    ph, ptr, _pw = parts
    need = pv.warp_nbytes(src.slabs)
    assert need == ph.nbytes + ptr.nbytes
    assert pv.warp_parts(src.slabs, need - 1) is None and pv.warp_parts(src.slabs, need)
    assert _vq.warp_budget(src.n_samples) == max(8 * src.n_samples, 256 << 20)
    # a budget just too small for it: the four-tap form is read, with the same values
    monkeypatch.setattr(_vq, "WARP_MIN_BUDGET", need - 1)
    monkeypatch.setattr(_vq, "WARP_BYTES_PER_SAMPLE", 0)
    small = load_lfz(res.path)
    assert small.packed_fetch is _predictive.fetch_vqp1_pow2
    monkeypatch.setattr(_vq, "WARP_MIN_BUDGET", need)
    fits = load_lfz(res.path)
    assert fits.packed_fetch is _predictive.fetch_pw
    assert np.array_equal(small.decode_slab(1), fits.decode_slab(1))


def test_cells_fit_the_same_budget_or_are_not_built(tmp_path: Path, monkeypatch: Any) -> None:
    """Cells come on top of the phase images (the pointers are dropped once they are
    built): a budget that holds the warped form but not the cells reads the warped form."""
    lf = synthetic_lf(nv=4, nu=4, nt=32, ns=32, n_slabs=2)
    res = compress_lightfield(lf, tmp_path / "c.lfz", PRED.with_(max_disparity=1.0))
    src = load_lfz(res.path)
    ph, ptr, _pw = src.prediction.warp_parts(src.slabs)
    cell, cb = src.packed_src[:2]
    assert src.packed_fetch is _cells.fetch_vqpc22
    assert cell.nbytes == 8 * src.n_samples // 4  # one word per view and 2 x 2 st cell
    cells_need = ph.nbytes + cell.nbytes + cb.nbytes  # the codewords count too
    monkeypatch.setattr(_vq, "WARP_BYTES_PER_SAMPLE", 0)
    for budget, kind in ((cells_need, _cells.fetch_vqpc22), (cells_need - 1, _predictive.fetch_vqpw2222),
                         (ph.nbytes + ptr.nbytes - 1, _predictive.fetch_vqp1_pow2)):
        monkeypatch.setattr(_vq, "WARP_MIN_BUDGET", budget)
        got = load_lfz(res.path)
        assert got.packed_fetch is kind
        assert np.array_equal(got.decode_slab(1), src.decode_slab(1))


@pytest.mark.parametrize(("tile", "kind"), [((2, 2, 2, 2), "fetch_vqpc22"),
                                            ((1, 2, 4, 2), "fetch_vqpc")])
def test_cells_that_need_a_clamp_read_private_codewords(tmp_path: Path, monkeypatch: Any,
                                                         tile: Any, kind: str) -> None:
    """Cells add prediction and codeword with no clamp; where ``pred + cw`` leaves 0..255
    (saturated content), the cell reads a private codeword built at load, so every form
    still gives the clamped model's value."""
    lf = synthetic_lf(nv=5, nu=6, nt=13, ns=11, n_slabs=2, seed=3)
    sat = [np.clip((np.asarray(a, np.float64) - 128) * 3 + 128, 0, 255).astype(np.uint8)
           for a in lf.samples]
    lf = type(lf)(lf.slabs, sat)
    s = PRED.with_(tile=tile, codebook=16, ref_spacing=4, pred_block=4, pred_block_uv=2,
                   max_disparity=2.0)
    res = compress_lightfield(lf, tmp_path / "s.lfz", s)
    cells, taps = (_load(res.path, monkeypatch, f) for f in ("cells", "taps"))
    assert cells.packed_fetch.py_func.__name__ == kind
    (stage,) = cells.stages
    cb = cells.packed_src[1]
    n_shared = stage.n_codewords * stage.tile_samples
    n_fixed, rest = divmod(cb.size - n_shared, stage.tile[2] * stage.tile[3])
    assert rest == 0 and 0 < n_fixed < cells.packed_src[0].size  # some cells, not all
    for k in range(2):
        want = _model(cells, k)
        assert (want == 0).mean() > 0.05 and (want == 255).mean() > 0.05
        assert np.array_equal(cells.decode_slab(k), want)
    q = _queries(cells, 20_000)
    assert np.array_equal(cells.fetch_many(q), taps.fetch_many(q))


def test_phase_regions_hold_what_blocks_read() -> None:
    """A far shift in one corner block does not pad every phase image: each (reference,
    phase) region spans only the rows and columns its blocks read."""
    nt = ns = 32
    refs = [np.random.default_rng(0).integers(0, 256, (1, nt, ns, 3), dtype=np.uint8)]
    n_disp = 129  # up to 16 st pixels per uv step
    d_zero = (n_disp - 1) // 2
    ent = np.full((1, 1, nt // 4, ns // 4), d_zero, np.uint16)  # zero shift everywhere
    ent[0, 0, 0, 0] = d_zero + 63  # but the corner block: 63/4 px per step (15 phases)
    pv = ViewPrediction(refs, [np.array([[0, 0]], np.int64)], [ent], block_uv=4, block_st=4,
                        n_disp=n_disp)
    slab = make_slab(4, 4, ns, nt)
    pv.validate([slab])
    ph, ptr, pw = pv.warp_parts([slab])
    assert pv.warp_nbytes([slab]) == ph.nbytes + ptr.nbytes
    # the zero-shift image plus one 4-row region per far phase (at the shared width)
    assert ph.size <= nt * ns + 15 * 4 * ns
    whole = 16 * (nt + 2 * 48) * (ns + 2 * 48)  # every phase, padded by the largest shift
    assert ph.size < whole / 10
    g_col, g_row = (int(g) for g in slab.disparity_signs())
    for iv, iu, row, col in ((3, 3, 0, 0), (3, 2, 3, 1), (0, 0, 0, 0), (2, 3, 31, 31)):
        got = warp_lanes(ph, ptr, pw, 0, iv, iu, row, col)
        e = int(ent[0, 0, row // 4, col // 4]) - d_zero
        y, x = 4 * row - g_row * e * iv, 4 * col - g_col * e * iu  # quarter pixels
        ref = refs[0][0].astype(np.int64)

        def at(yy: int, xx: int, ref: Any = ref) -> Any:
            return ref[min(max(yy, 0), nt - 1), min(max(xx, 0), ns - 1)]

        fy, fx = y & 3, x & 3
        acc = ((4 - fy) * (4 - fx) * at(y >> 2, x >> 2) + (4 - fy) * fx * at(y >> 2, (x >> 2) + 1)
               + fy * (4 - fx) * at((y >> 2) + 1, x >> 2) + fy * fx * at((y >> 2) + 1, (x >> 2) + 1))
        want = (acc + 8) >> 4
        assert [(int(got) >> s) & 0xFFFF for s in (0, 16, 32)] == want.tolist()


def _as_version_2(data: bytes, header: dict[str, Any]) -> bytes:
    out = _rewrite_header(data, header)
    return out[:4] + (2).to_bytes(2, "little") + out[6:]


def test_phase_step_in_the_container(tmp_path: Path) -> None:
    lf = synthetic_lf(nv=4, nu=4, nt=16, ns=16)
    res = compress_lightfield(lf, tmp_path / "h.lfz", PRED.with_(phase_step=2))
    data = res.path.read_bytes()
    header, _ = _header(data)
    assert header["version"] == 3 and header["prediction"]["phase_step"] == 2
    assert load_lfz(res.path).prediction.phase_step == 2
    # version 2 files predate phase_step: one that claims a coarser step is refused
    (tmp_path / "v2.lfz").write_bytes(_as_version_2(data, {**header, "version": 2}))
    with pytest.raises(LfzError, match="phase_step in a version 2 file"):
        load_lfz(tmp_path / "v2.lfz")
    # and a version 2 predictive file as version 2 wrote it (no field: quarter pixels) reads
    q = compress_lightfield(lf, tmp_path / "q.lfz", PRED)
    qdata = q.path.read_bytes()
    qh, _ = _header(qdata)
    qh = {**qh, "version": 2}
    qh["prediction"] = {k: v for k, v in qh["prediction"].items() if k != "phase_step"}
    (tmp_path / "q2.lfz").write_bytes(_as_version_2(qdata, qh))
    old = load_lfz(tmp_path / "q2.lfz")
    assert old.prediction.phase_step == 1
    assert np.array_equal(old.decode_slab(0), q.source.decode_slab(0))


def test_warp_settings_refused() -> None:
    for kw in ({"phase_step": 3}, {"phase_step": 0}, {"mode": "warp", "shear": 1.0}):
        with pytest.raises(ValueError):
            CompressionSettings(**kw)  # type: ignore[arg-type]
