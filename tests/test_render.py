"""The CPU renderer against analytic ground truth, the numpy baseline, and real data."""

from __future__ import annotations

import numpy as np
import pytest
from _planes import (
    ST_Z,
    planes_scene,
    psnr,
    slab_pair,
)

from lightslab.lightfield import (
    AnalyticScene,
    LightField,
    LightSlab,
    PinholeCamera,
    camera_uvst,
    four_slab_box,
    look_at,
)
from lightslab.lightfield.formats import load_lightfield
from lightslab.viewer import (
    MODES,
    RenderError,
    render_camera,
    render_camera_full,
    render_camera_numpy,
    render_uv_view,
)


def view_camera(size: int = 96) -> PinholeCamera:
    return PinholeCamera(
        150, 150, (size - 1) / 2, (size - 1) / 2, size, size, look_at([0.23, -0.17, -0.6], [0, 0, ST_Z])
    )


@pytest.fixture(scope="module")
def density_errors() -> dict[tuple[int, int], dict[str, float]]:
    scene = planes_scene()
    cam = view_camera()
    truth = scene.render(cam)
    out: dict[tuple[int, int], dict[str, float]] = {}
    for n_uv, n_st in ((4, 32), (8, 64), (16, 128)):
        slab = slab_pair(n_uv, n_st)
        lf = LightField([slab], [scene.sample_slab(slab)], background_rgb=(20, 30, 40))
        _, valid = camera_uvst(cam, slab)
        out[(n_uv, n_st)] = {
            m: float(np.mean((render_camera(lf, cam, m)[valid].astype(float) - truth[valid]) ** 2))
            for m in ("nearest", "uv", "uvst")
        }
    return out


def test_error_falls_as_density_rises(density_errors: dict) -> None:
    for mode in ("nearest", "uv", "uvst"):
        mse = [density_errors[k][mode] for k in sorted(density_errors)]
        assert mse[0] > mse[1] > mse[2], (mode, mse)


def test_uvst_beats_uv_beats_nearest(density_errors: dict) -> None:
    for key, e in density_errors.items():
        assert e["uvst"] <= e["uv"] <= e["nearest"], (key, e)


def test_texture_on_the_st_plane_renders_near_exactly_with_uv() -> None:
    """Radiance constant over uv for every st point: uv interpolation only resamples st.
    Bound: PSNR > 40 dB against exact rays (st texture smooth at the st sampling rate)."""
    scene = AnalyticScene().add_plane([0, 0, ST_Z], [1, 0, 0], [0, 1, 0], (2, 2), freq=0.4)
    slab = slab_pair(4, 128)
    lf = LightField([slab], [scene.sample_slab(slab)])
    cam = view_camera()
    _, valid = camera_uvst(cam, slab)
    truth = scene.render(cam)
    for mode in ("uv", "uvst"):
        img = render_camera(lf, cam, mode)
        assert psnr(img[valid], truth[valid]) > 40.0, mode


def test_kernel_matches_numpy_reference() -> None:
    """Same coverage; colours within the kernel's 8-bit weight rounding (<= 2 levels)."""
    scene = planes_scene()
    slabs = four_slab_box(half_uv=4, uv_n=6, st_n=48)
    lf = LightField(slabs, [scene.sample_slab(s) for s in slabs])
    cam = PinholeCamera(90, 90, 47.5, 40.2, 96, 80, look_at([1.2, 0.4, 2.5], [0, 0, 0]))
    for mode in ("nearest", "uv", "uvst"):
        a = render_camera(lf, cam, mode).astype(int)
        b = render_camera_numpy(lf, cam, mode).astype(int)
        diff = np.abs(a - b).max(axis=-1)
        assert (diff > 2).mean() < 1e-3, mode  # boundary pixels may pick another slab
        assert np.median(diff) <= 1


def test_uv_view_at_grid_points_reproduces_stored_images() -> None:
    rng = np.random.default_rng(0)
    slab = slab_pair(5, 24)
    samples = rng.integers(0, 256, (*slab.shape, 3), dtype=np.uint8)
    lf = LightField([slab], [samples])
    for mode in ("nearest", "uv", "uvst"):
        assert np.array_equal(render_uv_view(lf, 2, 3, 0, mode), samples[2, 3])
    mid = render_uv_view(lf, 1.5, 0, 0, "uv").astype(float)
    expect = 0.5 * (samples[1, 0].astype(float) + samples[2, 0])
    assert np.abs(mid - expect).max() <= 1.0


def test_synthetic_aperture_averages_uv_samples() -> None:
    rng = np.random.default_rng(1)
    slab = slab_pair(5, 16)
    samples = rng.integers(0, 256, (*slab.shape, 3), dtype=np.uint8)
    lf = LightField([slab], [samples])
    img = render_uv_view(lf, 2, 2, 0, "nearest", aperture=3).astype(float)
    expect = samples[1:4, 1:4].astype(float).mean(axis=(0, 1))
    assert np.abs(img - expect).max() <= 0.51
    # at the grid corner, offsets outside the grid are dropped (2 x 2 block)
    corner = render_uv_view(lf, 0, 0, 0, "nearest", aperture=3).astype(float)
    assert np.abs(corner - samples[0:2, 0:2].astype(float).mean(axis=(0, 1))).max() <= 0.51


def test_disparity_refocuses_on_a_plane_off_the_st_plane() -> None:
    """A plane at depth z has disparity D = (1/z - 1/ST_Z) * ST_Z ... measured here
    directly: the D that maximises sharpness agrees with the geometric prediction."""
    scene = AnalyticScene().add_plane([0, 0, 6.0], [1, 0, 0], [0, 1, 0], (9, 9), freq=1.0)
    slab = slab_pair(9, 64)
    lf = LightField([slab], [scene.sample_slab(slab)])
    # Between adjacent uv samples (2/8 apart) a point at z = 6 moves on st by
    # du * (1 - ST_Z/6) ... in st pixels (64 over 2 units): predicted D.
    du = 2 / 8
    predicted = du * (1 - ST_Z / 6.0) * 64 / 2
    center = render_uv_view(lf, 4, 4, 0, "nearest")
    errs = {}
    for D in (0.0, predicted, -predicted):
        img = render_uv_view(lf, 4, 4, 0, "uvst", disparity=D, aperture=5)
        errs[D] = float(np.mean((img.astype(float) - center) ** 2))
    assert errs[predicted] < errs[0.0] < errs[-predicted]


def test_background_and_no_nan_when_camera_sees_nothing() -> None:
    slab = slab_pair(4, 16)
    lf = LightField([slab], [np.full((*slab.shape, 3), 200, np.uint8)], background_rgb=(1, 2, 3))
    for eye, target in (([0, 0, 10], [0, 0, 20]), ([0, 0, 2], [0, 0, -5]), ([5, 5, 5], [9, 9, 9])):
        cam = PinholeCamera(50, 50, 15.5, 15.5, 32, 32, look_at(eye, target))
        res = render_camera_full(lf, cam, "uvst")
        assert (res.coverage == -1).all()
        assert (res.image == [1, 2, 3]).all()


def test_bad_render_arguments() -> None:
    slab = slab_pair(4, 16)
    lf = LightField([slab], [np.zeros((*slab.shape, 3), np.uint8)])
    assert list(MODES) == ["nearest", "uv", "uvst", "depth"]  # depth: tests/test_depth.py
    with pytest.raises(RenderError, match="mode 'cubic'; choose one of nearest, uv, uvst, depth"):
        render_uv_view(lf, 0, 0, 0, "cubic")
    with pytest.raises(RenderError, match="outside"):
        render_uv_view(lf, 7, 0)
    with pytest.raises(RenderError, match="aperture"):
        render_uv_view(lf, 0, 0, aperture=0)
    with pytest.raises(RenderError, match="slab"):
        render_uv_view(lf, 0, 0, slab=3)


# -- real data ------------------------------------------------------------------------------
def test_lego_withheld_views(lego_dir) -> None:  # type: ignore[no-untyped-def]
    """Slab from the even rows and columns (9 x 9); odd positions are withheld photographs
    rendered at fractional uv positions. PSNR per mode is printed; uv and uvst beat nearest."""
    full = load_lightfield(lego_dir)
    samples = full.sample_array(0)
    sub = samples[::2, ::2]
    s0 = full.slabs[0]
    slab = LightSlab(s0.uv, s0.st, (sub.shape[1], sub.shape[0]), s0.st_samples)
    lf = LightField([slab], [np.ascontiguousarray(sub)])
    results: dict[str, list[float]] = {m: [] for m in ("nearest", "uv", "uvst")}
    for r, c in ((1, 1), (7, 9), (9, 3), (15, 15), (5, 12)):
        real = samples[r, c]
        for mode in results:
            results[mode].append(psnr(render_uv_view(lf, r / 2, c / 2, 0, mode), real))
    mean = {m: float(np.mean(v)) for m, v in results.items()}
    print("Lego Knights withheld-view PSNR (dB):", mean)
    assert mean["uv"] > mean["nearest"] + 1.0
    assert mean["uvst"] >= mean["uv"] - 0.5
    assert mean["uv"] > 25.0


def test_dragon_camera_between_two_slabs_has_no_seam(dragon_lid) -> None:  # type: ignore[no-untyped-def]
    """A camera at 45 degrees between slabs N (z = 10) and W (x = 10): pixels come from both
    slabs, and every pixel whose ray passes within 0.7 of the centre is covered (at 45
    degrees such a ray meets both st squares, half size 1.1, since 0.7 * sqrt(2) < 1.1)."""
    lf = load_lightfield(dragon_lid)
    eye = np.array([7.0, 0.3, 7.0])
    cam = PinholeCamera(700, 700, 63.5, 63.5, 128, 128, look_at(eye, [0, 0, 0], up=[0, 1, 0]))
    res = render_camera_full(lf, cam, "uvst")
    d = cam.pixel_directions()
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    closest = np.linalg.norm(np.cross(d, -eye), axis=-1)
    inner = closest < 0.7
    used = set(np.unique(res.coverage[inner]).tolist())
    assert used == {0, 1}, used
    assert (res.coverage[inner] >= 0).all()
    # the dragon itself (non-black) appears, drawn from both slabs
    lit = res.image.max(axis=-1) > 20
    assert {0, 1} <= set(np.unique(res.coverage[lit]).tolist())
