"""Slab geometry: quadrilaterals, index conventions, rays <-> (u, v, s, t), and the hard
cases that must stay numerically stable. Each test states the bound it checks."""

from __future__ import annotations

import numpy as np
import pytest

from lightslab.lightfield import (
    GeometryError,
    LightSlab,
    PinholeCamera,
    Quad,
    camera_uvst,
    look_at,
    slab_pixel_map,
)

TEX = [[0, 0], [1, 0], [1, 1], [0, 1]]


def square(z: float, half: float, w: float = 1.0, flip_y: bool = False, scale: float = 1.0) -> Quad:
    ys = [-half, -half, half, half] if not flip_y else [half, half, -half, -half]
    xs = [-half, half, half, -half]
    return Quad([[x * scale, y * scale, z * scale, w] for x, y in zip(xs, ys, strict=True)], TEX)


def parallel_slab(scale: float = 1.0, nuv: int = 8, nst: int = 64) -> LightSlab:
    return LightSlab(
        square(0, 1, scale=scale), square(5, 1, flip_y=True, scale=scale), (nuv, nuv), (nst, nst)
    )


def random_lines(slab: LightSlab, n: int, rng: np.random.Generator) -> np.ndarray:
    return np.concatenate([rng.uniform(0.02, 0.98, (n, 2)), rng.uniform(0.02, 0.98, (n, 2))], axis=1)


# -- quadrilaterals -------------------------------------------------------------------------
def test_quad_maps_corners_to_their_texture_coordinates() -> None:
    q = Quad([[0, 0, 0, 1], [2, 0, 0, 1], [3, 1, 0, 1], [0, 2, 0, 1]], TEX)
    X = q.tex_to_xyzw(np.array(TEX, float))
    X = X[:, :3] / X[:, 3:]
    assert np.allclose(X, q.corners_xyzw[:, :3], atol=1e-12)
    th = q.xyzw_to_tex_h(q.corners_xyzw)
    assert np.allclose(th[:, :2] / th[:, 2:], TEX, atol=1e-12)
    assert (th[:, 2] > 0).all()  # canonical sign inside the quad


@pytest.mark.stability
def test_non_planar_quad_is_refused_with_deviation(record_error) -> None:
    """Bound: a corner 0.01 off the plane of the other three is refused, naming the deviation."""
    with record_error.refused("quad 1 % off its plane", GeometryError, "not coplanar"):
        Quad([[0, 0, 0, 1], [1, 0, 0, 1], [1, 1, 0.01, 1], [0, 1, 0, 1]], TEX, name="bad uv")


@pytest.mark.parametrize(
    ("corners", "tex", "message"),
    [
        ([[0, 0, 0, 1], [1, 0, 0, 1], [2, 0, 0, 1], [3, 0, 0, 1]], TEX, "collinear"),
        ([[0, 0, 0, 1], [1, 0, 0, 1], [1, 1, 0, 0], [0, 1, 0, 1]], TEX, "mix finite"),
        ([[0, 0, 0, 1], [1, 1, 0, 1], [1, 0, 0, 1], [0, 1, 0, 1]], TEX, "not convex"),
        (
            [[0, 0, 0, 1], [1, 0, 0, 1], [1, 1, 0, 1], [0, 1, 0, 1]],
            [[0, 0], [1, 0], [2, 0], [3, 0]],
            "zero area",
        ),
    ],
)
@pytest.mark.stability
def test_degenerate_quads_are_refused(corners: list, tex: list, message: str, record_error) -> None:
    """Bound: degenerate corners or texture coordinates are refused, saying which."""
    with record_error.refused(f"degenerate quad ({message})", GeometryError, message):
        Quad(corners, tex)


def test_negative_w_corners_are_the_same_points() -> None:
    a = Quad([[0, 0, 0, 1], [1, 0, 0, 1], [1, 1, 0, 1], [0, 1, 0, 1]], TEX)
    b = Quad([[0, 0, 0, -1], [-1, 0, 0, -1], [1, 1, 0, 1], [0, -2, 0, -2]], TEX)
    pa = a.tex_to_xyzw([0.3, 0.6])
    pb = b.tex_to_xyzw([0.3, 0.6])
    assert np.allclose(pa[:3] / pa[3], pb[:3] / pb[3], atol=1e-12)


def test_slab_rejects_inconsistent_sample_counts() -> None:
    with pytest.raises(GeometryError, match="uv_samples"):
        LightSlab(square(0, 1), square(1, 1), (0, 4), (8, 8))
    with pytest.raises(GeometryError, match="same plane"):
        LightSlab(square(0, 1), square(0, 2), (4, 4), (8, 8))


# -- sample-centre conventions ----------------------------------------------------------------
def test_index_conventions_match_docstring() -> None:
    slab = parallel_slab(nuv=5, nst=10)
    assert np.allclose(slab.uv_to_index([[0, 0], [1, 1], [0.5, 0.25]]), [[0, 0], [4, 4], [2, 1]])
    # st: column c at s = (c + 0.5) / NS; row r at t = 1 - (r + 0.5) / NT.
    assert np.allclose(slab.st_to_index([[0.05, 0.95]]), [[0, 0]])
    assert np.allclose(slab.st_to_index([[0.95, 0.05]]), [[9, 9]])
    icr = np.array([[3.25, 7.5]])
    assert np.allclose(slab.st_to_index(slab.index_to_st(icr)), icr)


# -- rays <-> uvst ------------------------------------------------------------------------------
@pytest.mark.stability
def test_ray_uvst_round_trip_is_exact(record_error) -> None:
    """Bound: |uvst -> ray -> uvst| < 1e-12 for random lines of a finite slab."""
    slab = parallel_slab()
    uvst = random_lines(slab, 2000, np.random.default_rng(1))
    o, d = slab.uvst_to_origin_dir(uvst)
    back, ok = slab.rays_to_uvst(o + 3.7 * d, d)  # any point on the line will do
    assert ok.all()
    record_error("uvst -> ray -> uvst, finite slab", np.abs(back - uvst).max(), 1e-12)
    # reversed direction is not a line of this slab
    _, ok_rev = slab.rays_to_uvst(o, -d)
    assert not ok_rev.any()


@pytest.mark.parametrize("which", ["uv", "st"])
@pytest.mark.stability
def test_plane_at_infinity_round_trip(which: str, record_error) -> None:
    """Bound: round trip < 1e-12 with either plane at infinity (w = 0 corners)."""
    inf = Quad([[-0.3, 0.3, 1, 0], [0.3, 0.3, 1, 0], [0.3, -0.3, 1, 0], [-0.3, -0.3, 1, 0]], TEX)
    fin = square(0, 1)
    if which == "st":
        slab = LightSlab(fin, inf, (8, 8), (32, 32))
    else:
        inf_uv = Quad(-inf.corners_xyzw, TEX)  # directions pointing back towards the viewer
        slab = LightSlab(inf_uv, square(3, 1, flip_y=True), (8, 8), (32, 32))
    uvst = random_lines(slab, 500, np.random.default_rng(2))
    o, d = slab.uvst_to_origin_dir(uvst)
    back, ok = slab.rays_to_uvst(o, d)
    assert ok.all()
    record_error(f"uvst -> ray -> uvst, {which} plane at infinity", np.abs(back - uvst).max(), 1e-12)


@pytest.mark.stability
def test_rays_nearly_parallel_to_the_planes_are_invalid_not_nan(record_error) -> None:
    """Rays within 1e-6 rad of parallel to the slab planes: finite uvst, all invalid."""
    slab = parallel_slab()
    ang = np.array([1e-6, 1e-7, 1e-9, 0.0, -1e-6])
    d = np.stack([np.cos(ang), np.zeros_like(ang), np.sin(ang)], axis=1)
    o = np.tile([0.0, 0.0, -1.0], (len(ang), 1))
    uvst, ok = slab.rays_to_uvst(o, d)
    record_error("rays 0..1e-6 rad from parallel: non-finite uvst", (~np.isfinite(uvst)).sum(), 0,
                 "values")
    record_error("rays 0..1e-6 rad from parallel: taken as valid", ok.sum(), 0, "rays")


@pytest.mark.stability
def test_camera_exactly_on_uv_plane(record_error) -> None:
    """A camera at a uv point: every valid pixel's u, v equals the camera's (< 1e-12)."""
    slab = parallel_slab()
    cam = PinholeCamera(60, 60, 31.5, 31.5, 64, 64, look_at([0.2, -0.1, 0.0], [0, 0, 5]))
    uvst, valid = camera_uvst(cam, slab)
    assert valid.mean() > 0.1
    err = np.abs(uvst[valid][:, :2] - [0.6, 0.45]).max()
    record_error("camera on the uv plane: u, v of every pixel", err, 1e-12)


@pytest.mark.parametrize("scale", [1.0, 1e4])
@pytest.mark.stability
def test_float32_against_float64_at_scale(scale: float, record_error) -> None:
    """Coordinates at 1e4 (mm): evaluating the per-camera pixel maps in float32 moves st by
    < 0.01 st pixels (256 samples), and float64 matches exact ray intersection < 1e-9."""
    slab = parallel_slab(scale=scale, nst=256)
    cam = PinholeCamera(
        300,
        300,
        99.5,
        99.5,
        200,
        200,
        look_at(np.array([0.1, 0.2, -2.0]) * scale, np.array([0, 0, 5]) * scale),
    )
    m = slab_pixel_map(cam, slab)
    ys, xs = np.mgrid[0:200, 0:200]
    p = np.stack([xs, ys, np.ones_like(xs)], axis=-1).astype(np.float64)
    h64 = p @ m.A_st.T
    h32 = p.astype(np.float32) @ m.A_st.astype(np.float32).T
    st64 = h64[..., :2] / h64[..., 2:]
    st32 = h32[..., :2] / h32[..., 2:]
    record_error(f"pixel maps in float32 at scale {scale:g}", np.abs(st64 - st32).max() * 256, 0.01,
                 "st px")
    uvst, valid = camera_uvst(cam, slab)
    d = cam.pixel_directions()
    ref, ok = slab.rays_to_uvst(np.broadcast_to(cam.centre, d.shape), d)
    assert (ok == valid).mean() > 0.999
    record_error(f"pixel maps vs exact intersection at scale {scale:g}",
                 np.abs(ref[valid & ok] - uvst[valid & ok]).max(), 1e-9)


@pytest.mark.stability
def test_camera_behind_every_slab_sees_nothing(record_error) -> None:
    """Bound: a camera beyond st, or between the planes facing uv, sees no valid pixel."""
    slab = parallel_slab()
    cam = PinholeCamera(60, 60, 31.5, 31.5, 64, 64, look_at([0, 0, 10], [0, 0, 20]))
    assert slab_pixel_map(cam, slab).culled
    record_error("camera beyond st: valid pixels", camera_uvst(cam, slab)[1].sum(), 0, "px")
    # between the planes looking back at uv: lines run st -> uv, wrong orientation
    cam2 = PinholeCamera(60, 60, 31.5, 31.5, 64, 64, look_at([0, 0, 2], [0, 0, -5]))
    record_error("camera between the planes facing uv: valid pixels", camera_uvst(cam2, slab)[1].sum(),
                 0, "px")
