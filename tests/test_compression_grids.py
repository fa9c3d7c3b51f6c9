"""Compression on any uv grid: odd, prime, non-square, 1 x N and single-view grids encode,
decode and fetch alike, and reference views are placed without spending one on a view or
two left over past a multiple of the spacing."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from lightslab.compression import CompressionSettings, compress_lightfield, load_lfz, psnr
from lightslab.compression._predict import ref_positions
from lightslab.lightfield import LightField, unpack_rgb
from lightslab.lightfield.formats import stanford_slab

FAST = CompressionSettings(codebook=64, codebook2=16, niter=4, train_fraction=0.5)
PRED = FAST.with_(mode="predictive", pred_block=4, pred_block_uv=4, max_disparity=2.0)
SETTINGS = {
    "ordered": FAST.with_(mode="ordered"),
    "residual": FAST.with_(mode="residual"),
    "pred_refs8": PRED.with_(tile=(4, 4, 2, 2), ref_spacing=8, ref_quality=95),
    "pred_refs4": PRED.with_(ref_spacing=4, ref_quality=90),
    "warp_refs8": PRED.with_(mode="warp", codebook=1, ref_spacing=8, ref_quality=95),
}
GRIDS = [(9, 9), (11, 7), (5, 13), (1, 17), (17, 1), (1, 1)]


def plane_field(nv: int, nu: int, n: int = 16, d_px: float = 0.75, seed: int = 0) -> LightField:
    """Views (nv x nu, n x n pixels) of one smooth textured plane at ``d_px`` st pixels
    per uv step, shifted the way :meth:`LightSlab.disparity_signs` says (bilinear)."""
    slab = stanford_slab(nu, nv, n, n, "plane")
    g_col, g_row = slab.disparity_signs()
    pad = int(abs(d_px) * max(nv, nu)) + 4
    rng = np.random.default_rng(seed)
    big = cv2.GaussianBlur(rng.integers(0, 256, (n + 2 * pad, n + 2 * pad, 3)).astype(
        np.float32), (0, 0), 1.5)
    a = np.empty((nv, nu, n, n, 3), np.uint8)
    for iv in range(nv):
        for iu in range(nu):
            m = np.array([[1, 0, pad - g_col * d_px * iu], [0, 1, pad - g_row * d_px * iv]],
                         np.float32)
            img = cv2.warpAffine(big, m, (n, n), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP)
            a[iv, iu] = np.clip(np.round(img), 0, 255).astype(np.uint8)
    return LightField([slab], [a])


def _old_ref_positions(n: int, spacing: int) -> list[int]:
    """The placement before: the centre of each run of ``spacing`` views."""
    start = np.arange(0, n, spacing)
    end = np.minimum(start + spacing, n) - 1
    return ((start + end + 1) // 2).tolist()


@pytest.mark.parametrize("spacing", [1, 2, 3, 4, 8])
def test_reference_placement_bounds(spacing: int) -> None:
    for n in range(1, 41):
        pos = ref_positions(n, spacing)
        assert pos.tolist() == sorted(set(pos.tolist())) and pos[0] >= 0 and pos[-1] < n
        farthest = np.abs(np.arange(n)[:, None] - pos[None, :]).min(axis=1).max()
        assert farthest <= spacing // 2, (n, spacing, pos.tolist())
        assert len(pos) <= len(_old_ref_positions(n, spacing)), (n, spacing)
        if n % spacing == 0:  # multiples keep their placement
            assert pos.tolist() == _old_ref_positions(n, spacing)


def test_no_reference_for_a_leftover_view() -> None:
    # the old placement paid a third reference for view 16 alone (4, 12, 16)
    assert ref_positions(17, 8).tolist() == [4, 12]
    assert ref_positions(9, 8).tolist() == [4]
    assert ref_positions(17, 4).tolist() == [2, 6, 10, 14]
    assert ref_positions(13, 4).tolist() == [2, 6, 10]
    assert ref_positions(1, 8).tolist() == [0]


@pytest.mark.parametrize("grid", GRIDS, ids=[f"{v}x{u}" for v, u in GRIDS])
@pytest.mark.parametrize("name", list(SETTINGS))
def test_any_grid_encodes_decodes_and_fetches(tmp_path: Path, grid: tuple[int, int],
                                              name: str) -> None:
    nv, nu = grid
    lf = plane_field(nv, nu)
    res = compress_lightfield(lf, tmp_path / "g.lfz", SETTINGS[name])
    src = load_lfz(res.path)
    assert src.slabs[0].shape == lf.slabs[0].shape
    dec = src.decode_slab(0)
    assert dec.shape == lf.samples[0].shape
    # the file decodes to what the encoder measured
    assert psnr(lf, src) == pytest.approx(res.psnr_db, abs=1e-9)
    assert res.psnr_db > (22.0 if name == "warp_refs8" else 26.0), res.psnr_db
    # random access: every sample, in a shuffled order, through fetch_many (and out=)
    shape = lf.slabs[0].shape
    q = np.stack(np.meshgrid(*[np.arange(n) for n in shape], indexing="ij"), -1).reshape(-1, 4)
    q = q[np.random.default_rng(1).permutation(len(q))]
    kvurc = np.concatenate([np.zeros((len(q), 1), np.int64), q], axis=1)
    out = np.empty(len(q), np.uint32)
    got = src.fetch_many(kvurc, out=out)
    assert got is out
    want = dec[q[:, 0], q[:, 1], q[:, 2], q[:, 3]]
    np.testing.assert_array_equal(unpack_rgb(got), want)
    # the in-memory source the encoder returned reads the same
    np.testing.assert_array_equal(res.source.decode_slab(0), dec)


def test_prediction_references_on_odd_grids(tmp_path: Path) -> None:
    lf = plane_field(17, 9)
    res = compress_lightfield(lf, tmp_path / "p.lfz", SETTINGS["pred_refs8"])
    pv = load_lfz(res.path).prediction
    assert pv is not None
    ref_uv = pv.ref_uv[0][:-1]  # the flat grey one last
    assert sorted(map(tuple, ref_uv.tolist())) == [(4, 4), (12, 4)]


def test_odd_grid_costs_what_the_multiple_does(tmp_path: Path) -> None:
    """Warp files are references and entries: on 9 x 9 views (refs every 8th) the old
    placement coded four references where 8 x 8 codes one. Now the rate per view and the
    quality match the 8 x 8 grid's."""
    s = SETTINGS["warp_refs8"]
    odd = compress_lightfield(plane_field(9, 9, n=48), tmp_path / "o.lfz", s)
    even = compress_lightfield(plane_field(8, 8, n=48), tmp_path / "e.lfz", s)
    assert odd.ratio > 0.85 * even.ratio, (odd.ratio, even.ratio)
    assert odd.psnr_db > even.psnr_db - 0.5, (odd.psnr_db, even.psnr_db)


def test_tile_cut_to_a_thin_grid(tmp_path: Path) -> None:
    """A 1 x 17 grid coded with 2x2x2x2 tiles codes (1, 2, 2, 2) tiles (no row of padding
    views), records that tile, decodes to the same PSNR as the padded tile gave, and its
    codebook (half the dimensions) makes the file smaller than a 2 x 17 grid's."""
    thin = plane_field(1, 17)
    r = compress_lightfield(thin, tmp_path / "thin.lfz", SETTINGS["ordered"])
    src = load_lfz(tmp_path / "thin.lfz")
    assert r.settings.tile == (1, 2, 2, 2)
    assert src.stages[0].tile == (1, 2, 2, 2)
    assert psnr(thin, src) == pytest.approx(r.psnr_db)
    wide = plane_field(2, 17)
    r2 = compress_lightfield(wide, tmp_path / "wide.lfz", SETTINGS["ordered"])
    assert r2.settings.tile == (2, 2, 2, 2)
    assert r.file_bytes < r2.file_bytes
    # a second compression with the recorded settings gives the same bytes
    r3 = compress_lightfield(thin, tmp_path / "again.lfz", r.settings)
    assert (tmp_path / "again.lfz").read_bytes() == (tmp_path / "thin.lfz").read_bytes()
    assert r3.settings == r.settings
