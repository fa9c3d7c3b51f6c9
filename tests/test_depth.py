"""Depth estimation and the depth-corrected render mode on analytic scenes whose
depth is known exactly: two textured planes, one partly in front of the st plane (its edge
an occlusion boundary), one behind it."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest
from _planes import (
    BACK_Z,
    FRONT_HALF,
    FRONT_X,
    FRONT_Z,
    ST_Z,
    TEX,
    planes_scene,
    psnr,
    slab_pair,
)

from lightslab.lightfield import (
    AnalyticScene,
    LightField,
    LightSlab,
    PinholeCamera,
    Quad,
    SlabDepth,
    four_slab_box,
    look_at,
)
from lightslab.viewer import (
    MODES,
    DepthError,
    RenderError,
    disparity_of_points,
    estimate_depth,
    render_camera,
    render_camera_full,
    render_uv_view,
)


def uv_view_truth(scene: AnalyticScene, slab: LightSlab, row: float, col: float) -> np.ndarray:
    """Exact rays of ``render_uv_view``: from uv grid position (col, row) through every st
    sample centre."""
    nt, ns = slab.shape[2:]
    o = slab.uv.tex_to_xyzw(slab.index_to_uv(np.array([col, row])))
    o = o[:3] / o[3]
    c, r = np.meshgrid(np.arange(ns, dtype=float), np.arange(nt, dtype=float))
    X = slab.st.tex_to_xyzw(slab.index_to_st(np.stack([c, r], axis=-1)))
    d = X[..., :3] / X[..., 3:] - o
    rgb = scene.radiance(np.broadcast_to(o, d.shape).copy(), d)
    return np.clip(rgb + 0.5, 0, 255).astype(np.uint8)


def true_disparity(slab: LightSlab) -> np.ndarray:
    """(NV, NU, NT, NS) exact disparity of the planes scene (which plane each ray hits)."""
    nv, nu, nt, ns = slab.shape
    iu, iv = np.meshgrid(np.arange(nu, dtype=float), np.arange(nv, dtype=float))
    Oh = slab.uv.tex_to_xyzw(slab.index_to_uv(np.stack([iu, iv], -1)))
    O = Oh[..., :3] / Oh[..., 3:]
    c, r = np.meshgrid(np.arange(ns, dtype=float), np.arange(nt, dtype=float))
    Sh = slab.st.tex_to_xyzw(slab.index_to_st(np.stack([c, r], -1)))
    S = Sh[..., :3] / Sh[..., 3:]
    O = O[:, :, None, None]
    d = S[None, None] - O
    lam = (FRONT_Z - O[..., 2]) / d[..., 2]
    hit = O + lam[..., None] * d
    front = (np.abs(hit[..., 0] - FRONT_X) <= FRONT_HALF[0]) & (np.abs(hit[..., 1]) <= FRONT_HALF[1])
    d_front, d_back = disparity_of_points(slab, np.array([[0, 0, FRONT_Z], [0, 0, BACK_Z]]))
    return np.where(front, d_front, d_back)


@pytest.fixture(scope="module")
def planes() -> tuple[AnalyticScene, LightField]:
    slab = slab_pair(5, 64)
    scene = planes_scene()
    return scene, LightField([slab], [scene.sample_slab(slab)])


@pytest.fixture(scope="module")
def planes_depth(planes: tuple[AnalyticScene, LightField]) -> SlabDepth:
    return estimate_depth(planes[1], progress=False)


# -- geometry ---------------------------------------------------------------------------------
def wide_slab(n_uv: int, n_st: int) -> LightSlab:
    """As :func:`slab_pair` with the uv quad twice as wide as high (a gantry's usual travel):
    a uv row step is half a column step, so a point's row shift is half its column shift."""
    uv = Quad([[-1, -0.5, 0, 1], [1, -0.5, 0, 1], [1, 0.5, 0, 1], [-1, 0.5, 0, 1]], TEX)
    st = Quad([[-1, 1, ST_Z, 1], [1, 1, ST_Z, 1], [1, -1, ST_Z, 1], [-1, -1, ST_Z, 1]], TEX)
    return LightSlab(uv, st, (n_uv, n_uv), (n_st, n_st))


@pytest.mark.parametrize("make", [slab_pair, wide_slab], ids=["square", "wide"])
def test_disparity_of_points_is_the_shift_between_uv_samples(make: Any) -> None:
    """The st index at which uv sample (iu, iv) sees a point moves by D * disparity_steps()
    per uv step, on both axes, for square and for 2:1 uv sampling."""
    slab = make(5, 64)
    sc, sr = slab.disparity_steps()
    assert abs(sr) == pytest.approx(1.0 if make is slab_pair else 0.5)
    pts = np.array([[0.2, -0.1, 3.0], [0.0, 0.0, ST_Z], [-0.3, 0.4, 9.0], [0.1, 0.1, 1e6]])
    D = disparity_of_points(slab, pts)
    assert D[1] == pytest.approx(0.0, abs=1e-9)
    assert D[0] < 0 < D[2] < D[3]  # nearer than st: negative; beyond: positive, growing
    for X, d in zip(pts, D, strict=True):
        cr = []
        for iu, iv in ((0, 0), (3, 0), (0, 2)):
            oh = slab.uv.tex_to_xyzw(slab.index_to_uv(np.array([iu, iv], float)))
            o = oh[:3] / oh[3]
            uvst, ok = slab.rays_to_uvst(o, X - o)
            assert ok
            cr.append(slab.st_to_index(uvst[2:]))
        np.testing.assert_allclose(cr[1][0] - cr[0][0], 3 * d * sc, atol=1e-6)
        np.testing.assert_allclose(cr[2][1] - cr[0][1], 2 * d * sr, atol=1e-6)
    with pytest.raises(ValueError, match="N, 3"):
        disparity_of_points(slab, np.zeros(3))


# -- the estimator ----------------------------------------------------------------------------
def test_estimator_recovers_known_disparity(
    planes: tuple[AnalyticScene, LightField], planes_depth: SlabDepth
) -> None:
    lf = planes[1]
    truth = true_disparity(lf.slabs[0])
    d = planes_depth
    assert d.disparity.shape == d.confidence.shape == lf.slabs[0].shape
    assert d.disparity.dtype == np.float32 and np.isfinite(d.disparity).all()
    assert ((d.confidence >= 0) & (d.confidence <= 1)).all()
    err = np.abs(d.disparity - truth)
    # every uv sample, not just the centre, gets a disparity map
    for iv, iu in ((0, 0), (2, 2), (4, 1)):
        assert np.median(err[iv, iu]) < 0.1, (iv, iu, np.median(err[iv, iu]))
    assert np.median(err) < 0.08
    assert np.mean(err < 0.5) > 0.9
    # confident samples are the accurate ones
    sure = d.confidence > 0.8
    assert sure.mean() > 0.5
    assert np.mean(err[sure] < 0.25) > 0.97
    # the two planes' disparities (about -4.3 and +2.5 st pixels per step) are told apart
    d_front, d_back = disparity_of_points(lf.slabs[0], np.array([[0, 0, FRONT_Z], [0, 0, BACK_Z]]))
    assert d_front < -3 and d_back > 1.5


def test_estimator_and_depth_mode_from_a_compressed_source(
    planes: tuple[AnalyticScene, LightField], tmp_path: Path
) -> None:
    """A .lfz VQ source is estimated from and rendered from through its own fetch: the same
    results as from its decoded samples."""
    from lightslab.compression import CompressionSettings, compress_lightfield, load_lfz

    lf = planes[1]
    settings = CompressionSettings(codebook=256, codebook2=16, niter=4, tile=(1, 1, 2, 2))
    src = load_lfz(compress_lightfield(lf, tmp_path / "p.lfz", settings).path)
    dec = src.to_lightfield()
    d = estimate_depth(src, progress=False, n_steps=17)
    np.testing.assert_array_equal(d.disparity, estimate_depth(dec, progress=False, n_steps=17).disparity)
    assert np.median(np.abs(d.disparity - true_disparity(lf.slabs[0]))) < 0.5
    np.testing.assert_array_equal(
        render_uv_view(src, 1.5, 2.5, 0, "depth", depth=d), render_uv_view(dec, 1.5, 2.5, 0, "depth", depth=d)
    )


def test_estimator_errors(planes: tuple[AnalyticScene, LightField]) -> None:
    lf = planes[1]
    with pytest.raises(DepthError, match="slab 2 out of range"):
        estimate_depth(lf, slab=2, progress=False)
    with pytest.raises(DepthError, match="n_steps"):
        estimate_depth(lf, n_steps=2, progress=False)
    with pytest.raises(DepthError, match="d_range"):
        estimate_depth(lf, d_range=(1.0, -1.0), progress=False)
    with pytest.raises(DepthError, match="aggregation"):
        estimate_depth(lf, aggregation="median", progress=False)
    one = LightSlab(lf.slabs[0].uv, lf.slabs[0].st, (1, 1), (16, 16))
    with pytest.raises(DepthError, match="single uv sample"):
        estimate_depth(LightField([one], [np.zeros((*one.shape, 3), np.uint8)]), progress=False)


# -- the depth mode ---------------------------------------------------------------------------
VIEWS = ((1.5, 2.5), (2.5, 1.5), (0.5, 0.5), (3.5, 3.5), (2.0, 0.5), (1.25, 2.75))


def test_depth_mode_beats_uvst_between_uv_samples(
    planes: tuple[AnalyticScene, LightField], planes_depth: SlabDepth
) -> None:
    scene, lf = planes
    assert "depth" in MODES
    gains = []
    for row, col in VIEWS:
        truth = uv_view_truth(scene, lf.slabs[0], row, col)
        p_uvst = psnr(render_uv_view(lf, row, col, 0, "uvst"), truth)
        p_depth = psnr(render_uv_view(lf, row, col, 0, "depth", depth=planes_depth), truth)
        assert p_depth >= p_uvst - 0.5, (row, col, p_depth, p_uvst)
        gains.append(p_depth - p_uvst)
    assert np.mean(gains) > 5.0, gains
    # on a uv sample the depth mode returns that sample's photograph (up to rounding)
    on = render_uv_view(lf, 2, 3, 0, "depth", depth=planes_depth)
    assert np.abs(on.astype(int) - lf.sample_array(0)[2, 3]).max() <= 1


def test_depth_mode_with_true_disparity_is_the_ceiling(
    planes: tuple[AnalyticScene, LightField], planes_depth: SlabDepth
) -> None:
    scene, lf = planes
    truth_d = SlabDepth(
        true_disparity(lf.slabs[0]).astype(np.float32), np.ones(lf.slabs[0].shape, np.float32)
    )
    for row, col in VIEWS[:3]:
        truth = uv_view_truth(scene, lf.slabs[0], row, col)
        # inside a 4-pixel margin: the reprojected reads stay on the st images there
        inner = (slice(4, -4), slice(4, -4))
        p_true = psnr(render_uv_view(lf, row, col, 0, "depth", depth=truth_d)[inner], truth[inner])
        p_est = psnr(render_uv_view(lf, row, col, 0, "depth", depth=planes_depth)[inner], truth[inner])
        p_uvst = psnr(render_uv_view(lf, row, col, 0, "uvst")[inner], truth[inner])
        # the estimate may edge past the truth where its low confidence blends in uvst
        assert p_true > 35 and p_true >= p_est - 2.0 and p_est > p_uvst + 8, (p_true, p_est, p_uvst)


def test_camera_view_between_uv_samples(
    planes: tuple[AnalyticScene, LightField], planes_depth: SlabDepth
) -> None:
    scene, lf = planes
    cam = PinholeCamera(220, 220, 47.5, 47.5, 96, 96, look_at([0.23, -0.17, -0.3], [0.1, 0, ST_Z]))
    truth = scene.render(cam)
    res = render_camera_full(lf, cam, "depth", depth=planes_depth)
    seen = res.coverage >= 0
    assert seen.mean() > 0.9
    p_uvst = psnr(render_camera(lf, cam, "uvst")[seen], truth[seen])
    p_depth = psnr(res.image[seen], truth[seen])
    assert p_depth > p_uvst + 5.0, (p_depth, p_uvst)
    # depth defaults to lf.depth where the light field carries it
    carried = LightField(lf.slabs, lf.samples, depth=[planes_depth])
    np.testing.assert_array_equal(
        render_camera(carried, cam, "depth"), render_camera(lf, cam, "depth", depth=planes_depth)
    )


def test_zero_confidence_falls_back_to_uvst(
    planes: tuple[AnalyticScene, LightField], planes_depth: SlabDepth
) -> None:
    """With no trust in the depth, mode depth is mode uvst (at the given focal plane), even
    with a wildly wrong disparity."""
    lf = planes[1]
    rng = np.random.default_rng(1)
    wrong = SlabDepth(
        rng.uniform(-9, 9, lf.slabs[0].shape).astype(np.float32), np.zeros(lf.slabs[0].shape, np.float32)
    )
    for D in (0.0, 1.5):
        a = render_uv_view(lf, 1.5, 2.5, 0, "depth", disparity=D, depth=wrong).astype(int)
        b = render_uv_view(lf, 1.5, 2.5, 0, "uvst", disparity=D).astype(int)
        assert np.abs(a - b).max() <= 1


def test_low_texture_is_never_much_worse_than_uvst() -> None:
    """A faint, nearly uniform scene: the estimate is unreliable, the fall-back holds the
    depth mode within 0.5 dB of uvst on every view."""
    slab = slab_pair(5, 48)
    scene = (
        AnalyticScene(background_rgb=(90.0, 90.0, 90.0))
        .add_plane([0.1, 0, 3.0], [1, 0, 0], [0, 1, 0], (0.4, 0.4), freq=0.2, seed=5)
        .add_plane([0, 0, 6.0], [1, 0, 0], [0, 1, 0], (5, 5), freq=0.15, seed=6)
    )
    lf = LightField([slab], [scene.sample_slab(slab)])
    d = estimate_depth(lf, progress=False, n_steps=17)
    for row, col in VIEWS:
        truth = uv_view_truth(scene, slab, row, col)
        p_uvst = psnr(render_uv_view(lf, row, col, 0, "uvst"), truth)
        p_depth = psnr(render_uv_view(lf, row, col, 0, "depth", depth=d), truth)
        assert p_depth >= p_uvst - 0.5, (row, col, p_depth, p_uvst)


def test_multi_slab_camera() -> None:
    """Four slabs around a sphere-and-card scene: a uv view between samples of each slab is
    better than uvst; an oblique camera drawing two slabs stays within the fall-back bound
    (it gains nothing here: rays 45 degrees off the slab axis); one drawn slab without depth
    is a RenderError naming it."""
    scene = (
        AnalyticScene()
        .add_sphere([0, 0, 0], 0.7, freq=1.0)
        .add_plane([0, 0, -0.3], [1, 0, 0], [0, 1, 0], (1.0, 1.0), freq=0.8)
    )
    slabs = four_slab_box(half_uv=4.0, half_st=1.1, uv_n=9, st_n=48)
    lf = LightField(slabs, [scene.sample_slab(s) for s in slabs])
    depth = [estimate_depth(lf, k, progress=False, n_steps=25) for k in range(4)]
    gains = []
    for k in range(4):
        truth_k = uv_view_truth(scene, slabs[k], 3.5, 3.5)
        p_u = psnr(render_uv_view(lf, 3.5, 3.5, k, "uvst"), truth_k)
        p_d = psnr(render_uv_view(lf, 3.5, 3.5, k, "depth", depth=depth), truth_k)  # type: ignore[arg-type]
        assert p_d >= p_u - 0.5, (k, p_d, p_u)
        gains.append(p_d - p_u)
    assert np.mean(gains) > 2.0, gains
    eye = np.array([3.3, 0.4, 3.1])
    cam = PinholeCamera(120, 120, 31.5, 31.5, 64, 64, look_at(eye, [0, 0, 0], up=[0, 1, 0]))
    truth = scene.render(cam)
    res = render_camera_full(lf, cam, "depth", depth=depth)  # type: ignore[arg-type]
    used = set(np.unique(res.coverage).tolist()) - {-1}
    assert len(used) >= 2, used
    seen = res.coverage >= 0
    p_uvst = psnr(render_camera(lf, cam, "uvst")[seen], truth[seen])
    p_depth = psnr(res.image[seen], truth[seen])
    assert p_depth >= p_uvst - 0.5, (p_depth, p_uvst)
    k_missing = min(used)
    partial: list[SlabDepth | None] = list(depth)
    partial[k_missing] = None
    with pytest.raises(RenderError, match=f"slab\\(s\\) {k_missing}"):
        render_camera(lf, cam, "depth", depth=partial)
    # a slab the camera does not draw may lack depth
    unused = sorted(set(range(4)) - used)
    if unused:
        partial = list(depth)
        partial[unused[0]] = None
        render_camera(lf, cam, "depth", depth=partial)


def test_depth_mode_errors(planes: tuple[AnalyticScene, LightField], planes_depth: SlabDepth) -> None:
    lf = planes[1]
    with pytest.raises(RenderError, match="needs per-sample depth"):
        render_uv_view(lf, 1.5, 1.5, 0, "depth")
    with pytest.raises(RenderError, match="needs per-sample depth"):
        render_camera(lf, PinholeCamera(50, 50, 15.5, 15.5, 32, 32, look_at([0, 0, -1], [0, 0, 4])), "depth")
    small = SlabDepth(np.zeros((2, 2, 4, 4), np.float32), np.zeros((2, 2, 4, 4), np.float32))
    with pytest.raises(RenderError, match="shape"):
        render_uv_view(lf, 1.5, 1.5, 0, "depth", depth=small)
    with pytest.raises(RenderError, match="aperture"):
        render_uv_view(lf, 1.5, 1.5, 0, "depth", aperture=3, depth=planes_depth)
    with pytest.raises(RenderError, match="2 slabs"):
        render_uv_view(lf, 1.5, 1.5, 0, "depth", depth=[planes_depth, planes_depth])
    with pytest.raises(RenderError, match="needs per-sample depth"):
        render_uv_view(lf, 1.5, 1.5, 0, "depth", depth=[None])


@pytest.mark.parametrize("make", [slab_pair, wide_slab], ids=["square", "wide"])
def test_refocus_and_depth_on_both_axes(make: Any) -> None:
    """One disparity is one depth on both uv axes, whatever the uv grid's aspect: a lone
    textured plane, rendered between uv samples along the rows and along the columns with
    the focal plane on it (uvst at its disparity) or with its true per-sample depth (depth
    mode), matches the exact rays. On the 2:1 slab a row shift is half a column shift, so a
    single sign-only step would defocus the row views."""
    slab = make(5, 64)
    scene = AnalyticScene(background_rgb=(20.0, 30.0, 40.0)).add_plane(
        [0, 0, BACK_Z], [1, 0, 0], [0, 1, 0], (5, 5), freq=1.2, seed=4)
    lf = LightField([slab], [scene.sample_slab(slab)])
    (d,) = disparity_of_points(slab, np.array([[0.0, 0.0, BACK_Z]]))
    assert abs(d) > 1.0  # far enough from st that a wrong step would show
    depth = SlabDepth(np.full(slab.shape, d, np.float32), np.ones(slab.shape, np.float32))
    for row, col in ((1.5, 2.0), (2.0, 1.5), (0.5, 3.5)):
        truth = uv_view_truth(scene, slab, row, col)
        focused = render_uv_view(lf, row, col, mode="uvst", disparity=float(d))
        fixed = render_uv_view(lf, row, col, mode="uvst")
        deep = render_uv_view(lf, row, col, mode="depth", depth=[depth])
        assert psnr(focused, truth) > psnr(fixed, truth) + 3.0, (row, col)
        assert psnr(focused, truth) > 30.0, (row, col, psnr(focused, truth))
        assert psnr(deep, truth) > 30.0, (row, col, psnr(deep, truth))
