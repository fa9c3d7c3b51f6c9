"""Keystone reprojection: st grid -> camera pixel maps, filters, speed and hard geometry."""

from __future__ import annotations

import time

import cv2
import numpy as np
import pytest

from lightslab.calibration import (
    FILTERS,
    KeystoneError,
    LensModel,
    build_keystone_map,
    exact_remap,
    reproject_to_st,
    st_to_pixel_homography,
)
from lightslab.calibration._keystone import Filter
from lightslab.lightfield import LightSlab, Quad, look_at

TEX = [[0, 0], [1, 0], [1, 1], [0, 1]]


def make_slab(st_half_mm: float = 125.0, st_z_mm: float = 500.0, n: int = 256) -> LightSlab:
    """uv = gantry plane z = 0, st = a square at z = st_z (world frame, mm, z forward)."""
    uv = Quad([[-500, 250, 0, 1], [500, 250, 0, 1], [500, -250, 0, 1], [-500, -250, 0, 1]], TEX)
    h = st_half_mm
    st = Quad(
        [[-h, h, st_z_mm, 1], [h, h, st_z_mm, 1], [h, -h, st_z_mm, 1], [-h, -h, st_z_mm, 1]], TEX
    )
    return LightSlab(uv, st, (16, 16), (n, n))


PINHOLE = LensModel.pinhole(600.0, 600.0, 319.5, 239.5, 640, 480)
OPENCV8 = LensModel.opencv8(
    np.array([[600.0, 0, 322.1], [0, 601.0, 238.4], [0, 0, 1]]),
    [-0.2, 0.06, 0.001, -0.0007, -0.005, 0.0, 0.0, 0.0],
    640,
    480,
)


def st_of_pixels(
    slab: LightSlab, T_world_cam: np.ndarray, lens: LensModel, q: np.ndarray
) -> np.ndarray:
    """Independent inverse path: pixel -> ray (lens unprojection) -> st plane intersection."""
    d_cam = lens.unproject(q)
    d_world = d_cam @ T_world_cam[:3, :3].T
    origin = np.broadcast_to(T_world_cam[:3, 3], d_world.shape)
    X_st_h = slab.st.plane
    o_h = np.concatenate([origin, np.ones((*origin.shape[:-1], 1))], -1)
    d_h = np.concatenate([d_world, np.zeros((*d_world.shape[:-1], 1))], -1)
    a = o_h @ X_st_h
    b = d_h @ X_st_h
    X = b[..., None] * o_h - a[..., None] * d_h
    th = slab.st.xyzw_to_tex_h(X)
    return th[..., :2] / th[..., 2:3]


def check_map(slab: LightSlab, T: np.ndarray, lens: LensModel, tol_st: float = 1e-9) -> tuple[float, float]:
    """Checks the map against the independent inverse path; returns (worst st error in st
    cells, its bound)."""
    km = build_keystone_map(slab, T, lens)
    ns, nt = slab.st_samples
    rows, cols = np.mgrid[0:nt, 0:ns]
    st_expected = slab.index_to_st(np.stack([cols, rows], -1).astype(float))
    v = km.valid
    assert v.any()
    st_back = st_of_pixels(slab, T, lens, km.map_xy[v])
    # st error in units of st cells
    err = np.abs(st_back - st_expected[v]) * np.array([ns, nt])
    bound = tol_st * max(ns, nt) + 1e-6
    assert err.max() < bound, err.max()
    # Invalid samples are really out of view: their st points project outside / behind.
    X = slab.st.tex_to_xyzw(st_expected[~v])
    p = X @ np.linalg.inv(T)[:3, :].T
    if len(p):
        q = lens.project(np.where(p[:, 2:3] > 0, p, 1.0))
        w, h = lens.imagersize
        inside = (
            (p[:, 2] > 1e-9)
            & (q[:, 0] >= -0.5 + 1e-6)
            & (q[:, 0] <= w - 0.5 - 1e-6)
            & (q[:, 1] >= -0.5 + 1e-6)
            & (q[:, 1] <= h - 0.5 - 1e-6)
        )
        assert not inside.any()
    return float(err.max()), bound


@pytest.mark.stability
def test_map_matches_independent_inverse_path(record_error) -> None:
    """Bound: the keystone map agrees with the independent inverse path within 1e-9 st
    cells per sample (pinhole) and 1e-7 (OpenCV8)."""
    slab = make_slab()
    T = look_at([300.0, -100.0, 0.0], [0.0, 0.0, 500.0], up=[0, 1, 0])
    record_error("keystone map vs inverse path, pinhole", *check_map(slab, T, PINHOLE), "st cells")
    record_error("keystone map vs inverse path, OpenCV8",
                 *check_map(slab, T, OPENCV8, tol_st=1e-7), "st cells")


@pytest.mark.stability
def test_homography_sign_and_conditioning(record_error) -> None:
    """Bound: the st -> pixel homography has unit norm (1e-12) and puts the st centre,
    straight ahead, on the principal point (1e-9 px), in front of the camera."""
    slab = make_slab()
    T = look_at([0.0, 0.0, 0.0], [0.0, 0.0, 500.0], up=[0, 1, 0])
    H = st_to_pixel_homography(slab, T, PINHOLE.K)
    record_error("homography norm - 1", abs(np.linalg.norm(H) - 1), 1e-12)
    p = H @ np.array([127.5, 127.5, 1.0])
    assert p[2] > 0  # in front of the camera
    # The st centre is straight ahead: principal point.
    record_error("st centre vs principal point", np.abs(p[:2] / p[2] - [319.5, 239.5]).max(), 1e-9, "px")


@pytest.mark.stability
def test_extreme_tilt_65_degrees(record_error) -> None:
    """Camera tilted 65 degrees (pan/tilt at the edge of the travel): still exact (1e-9 st
    cells per sample)."""
    slab = make_slab()
    ang = np.deg2rad(65)
    eye = [0.0, -500 * np.tan(ang), 0.0]  # the st centre seen 65 degrees off its normal
    T = look_at(eye, [0.0, 0.0, 500.0], up=[0, 0, -1])
    km = build_keystone_map(slab, T, PINHOLE)
    assert km.coverage > 0.5
    record_error("keystone map, camera tilted 65 deg", *check_map(slab, T, PINHOLE), "st cells")


@pytest.mark.stability
def test_st_plane_nearly_edge_on(record_error) -> None:
    """Viewed 88 degrees off the st normal: strong compression along one axis; the area
    filter supersamples that axis only (anisotropic) and the map stays exact (1e-7 st cells
    per sample); a flat image stays exactly flat."""
    slab = make_slab(n=128)
    ang = np.deg2rad(88)
    d = 2000.0
    eye = [0.0, -d * np.sin(ang), 500 - d * np.cos(ang)]
    T = look_at(eye, [0.0, 0.0, 500.0], up=[0, 0, -1])
    record_error("keystone map, st plane 88 deg off", *check_map(slab, T, PINHOLE, tol_st=1e-7), "st cells")
    km = build_keystone_map(slab, T, PINHOLE)
    fc, fr = km.footprint_px
    assert max(fc, fr) / min(fc, fr) > 5  # very anisotropic
    _, _, _, kc, kr = km.area_maps()
    assert (kc, kr) != (1, 1) or max(fc, fr) < 1
    img = np.full((480, 640, 3), 100, np.uint8)
    out = km.apply(img, "area")
    # a flat image stays flat (weights normalised)
    record_error("area filter 88 deg off, flat image", np.abs(out[km.valid].astype(int) - 100).max(), 0,
                 "levels")


@pytest.mark.stability
def test_h33_near_zero_and_behind_camera(record_error) -> None:
    """The st grid's first sample on the camera's principal plane (H33 -> 0): part of the
    st plane is behind the camera, the rest is mapped exactly (1e-7 st cells); no NaN, no
    wrap-around."""
    n = 128
    width = 400.0
    C = np.array([0.0, 0.0, 400.0])  # 100 mm in front of the st plane z = 500
    d = np.array([np.sin(np.deg2rad(60)), 0.0, np.cos(np.deg2rad(60))])  # tilted 60 deg
    x_pp = C[0] - (500 - C[2]) * d[2] / d[0]  # principal plane meets z = 500 at x = x_pp
    xl = x_pp - 0.5 * width / n  # so that sample column 0 (s = 0.5/n) lies at x_pp
    uv = Quad([[-500, 250, 0, 1], [500, 250, 0, 1], [500, -250, 0, 1], [-500, -250, 0, 1]], TEX)
    st = Quad(
        [
            [xl, 200, 500, 1],
            [xl + width, 200, 500, 1],
            [xl + width, -200, 500, 1],
            [xl, -200, 500, 1],
        ],
        TEX,
    )
    slab = LightSlab(uv, st, (16, 16), (n, n))
    T = look_at(C, C + d, up=[0, 1, 0])
    H = st_to_pixel_homography(slab, T, PINHOLE.K)
    assert abs(H[2, 2]) < 1e-9 * np.abs(H).max()
    km = build_keystone_map(slab, T, PINHOLE)
    assert np.isfinite(km.map_xy).all()
    assert 0 < km.coverage < 1
    assert not km.valid[:, 0].any()  # on the principal plane: not in front
    record_error("keystone map, H33 -> 0", *check_map(slab, T, PINHOLE, tol_st=1e-7), "st cells")


@pytest.mark.stability
def test_camera_behind_st_plane_sees_nothing_raises(record_error) -> None:
    """Bound: a camera looking away from the st plane is refused, never an empty map."""
    slab = make_slab()
    T = look_at([0.0, 0.0, 1000.0], [0.0, 0.0, 2000.0], up=[0, 1, 0])  # looking away
    with record_error.refused("camera looking away from st", KeystoneError, "sees none of the st plane"):
        build_keystone_map(slab, T, PINHOLE)


def smooth_image(seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    img = rng.random((480, 640, 3)) * 255
    return cv2.GaussianBlur(img, (0, 0), 2.5).astype(np.uint8)


def psnr(a: np.ndarray, b: np.ndarray) -> float:
    mse = float(np.mean((a.astype(float) - b.astype(float)) ** 2))
    return 10 * np.log10(255.0**2 / max(mse, 1e-12))


def test_filters_quantisation_cost_is_small() -> None:
    """cv2's 1/32 px positions against the exact float64 path, per filter."""
    slab = make_slab()
    T = look_at([250.0, 120.0, 0.0], [0.0, 0.0, 500.0], up=[0, 1, 0])
    km = build_keystone_map(slab, T, PINHOLE)
    img = smooth_image()
    for f in ("nearest", "bilinear", "bicubic", "lanczos4"):
        fast = km.apply(img, f, exact=False)
        exact = km.apply(img, f, exact=True)
        v = km.valid
        assert psnr(fast[v], exact[v]) > 45.0, f


def test_bilinear_under_5_ms() -> None:
    slab = make_slab()
    T = look_at([250.0, 120.0, 0.0], [0.0, 0.0, 500.0], up=[0, 1, 0])
    km = build_keystone_map(slab, T, PINHOLE)
    img = smooth_image()
    km.apply(img, "bilinear")
    times = []
    for _ in range(15):
        t0 = time.perf_counter()
        km.apply(img, "bilinear")
        times.append(time.perf_counter() - t0)
    assert float(np.median(times)) < 5e-3, times


def test_area_filter_antialiases_strong_keystone() -> None:
    """Minification (st cell ~4 camera px): area beats bilinear against a supersampled
    reference of the same st cells."""
    slab = make_slab(n=64)
    T = look_at([200.0, 0.0, 100.0], [0.0, 0.0, 500.0], up=[0, 1, 0])
    rng = np.random.default_rng(3)
    img = (rng.random((480, 640, 3)) * 255).astype(np.uint8)  # white noise: aliases badly
    km = build_keystone_map(slab, T, PINHOLE)
    assert min(km.footprint_px) > 2
    # reference: 16x16 exact bilinear sub-samples per cell, averaged
    from lightslab.calibration._keystone import _grid_rays, _rays_to_pixels

    q, _ = _rays_to_pixels(PINHOLE, _grid_rays(slab, T, 16, 16))
    ref = exact_remap(img, q, "bilinear").astype(float).reshape(64, 16, 64, 16, 3).mean(axis=(1, 3))
    v = km.valid
    p_area = psnr(km.apply(img, "area")[v], ref[v])
    p_bil = psnr(km.apply(img, "bilinear")[v], ref[v])
    assert p_area > p_bil + 5, (p_area, p_bil)
    assert p_area > 30


def test_reproject_one_shot_and_bad_shapes() -> None:
    slab = make_slab(n=32)
    T = look_at([0.0, 0.0, 0.0], [0.0, 0.0, 500.0], up=[0, 1, 0])
    img = smooth_image()
    for f in FILTERS:
        out, valid = reproject_to_st(img, slab, T, PINHOLE, f)
        assert out.shape == (32, 32, 3) and out.dtype == np.uint8 and valid.all()
    with pytest.raises(KeystoneError, match="640x480"):
        reproject_to_st(img[:100], slab, T, PINHOLE)
    with pytest.raises(KeystoneError, match="unknown filter"):
        reproject_to_st(img, slab, T, PINHOLE, "sinc")  # type: ignore[arg-type]


def test_pinhole_keystone_of_a_rendered_plane_is_exact() -> None:
    """A texture on the st plane, imaged by a tilted camera (exact inverse render), comes
    back onto the st grid: the reprojected slab image matches the texture."""
    slab = make_slab(n=128)
    tex = smooth_image(5)[:128, :128]  # the st image, rows top-first
    T = look_at([150.0, -80.0, 0.0], [0.0, 0.0, 500.0], up=[0, 1, 0])
    # Render: every camera pixel -> st (col,row) -> bilinear in the texture.
    ys, xs = np.mgrid[0:480, 0:640].astype(float)
    st = st_of_pixels(slab, T, PINHOLE, np.stack([xs, ys], -1))
    cr = slab.st_to_index(st)
    img = exact_remap(tex, cr, "bilinear")
    km = build_keystone_map(slab, T, PINHOLE)
    inner = km.valid.copy()
    inner[:2], inner[-2:], inner[:, :2], inner[:, -2:] = False, False, False, False
    floors: tuple[tuple[Filter, float], ...] = (
        ("bilinear", 36.0),
        ("bicubic", 38.0),
        ("lanczos4", 38.0),
    )
    for f, floor in floors:
        out = km.apply(img, f)
        assert psnr(out[inner], tex[inner]) > floor, f
