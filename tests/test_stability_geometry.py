"""Stability of the slab geometry (paper section 2): rays <-> (u, v, s, t) on projective
quads, planes at infinity, grazing rays, cameras on a plane, 1e-6 .. 1e6 scales.

Every case names its bound; ``record_error`` stores the measured worst error for
``make stability``. Errors are in texture units (the quad's side is 1) unless stated.
"""

from __future__ import annotations

import numpy as np
import pytest
from _stability import PROPERTY, Worst, few
from hypothesis import given
from hypothesis import strategies as st

from lightslab.lightfield import (
    GeometryError,
    LightSlab,
    PinholeCamera,
    Quad,
    camera_uvst,
    look_at,
)

pytestmark = pytest.mark.stability

TEX = [[0, 0], [1, 0], [1, 1], [0, 1]]
SEEDS = st.integers(0, 2**32 - 1)
EXPONENTS = st.integers(-6, 6)


def rotation(rng: np.random.Generator, max_deg: float) -> np.ndarray:
    """A rotation by up to ``max_deg`` about a random axis (Rodrigues)."""
    k = rng.normal(size=3)
    k /= np.linalg.norm(k)
    a = np.deg2rad(rng.uniform(-max_deg, max_deg))
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + np.sin(a) * K + (1 - np.cos(a)) * K @ K


def quad_corners(rng: np.random.Generator, jitter: float = 0.3) -> np.ndarray:
    """A convex but not parallelogram quad around the unit square [-1, 1]^2 (z = 0), so
    the texture map is a true projectivity."""
    base = np.array([[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]])
    xy = base + rng.uniform(-jitter, jitter, (4, 2))
    return np.column_stack([xy, np.zeros(4)])


def projective_slab(seed: int, scale: float = 1.0, offset: float = 0.0) -> LightSlab:
    """uv: a jittered quad in z = 0; st: another, tilted up to 50 degrees, 2..8 sides away.
    Everything times ``scale``, shifted by ``offset * scale`` along a random direction."""
    rng = np.random.default_rng(seed)
    uv = quad_corners(rng)
    R = rotation(rng, 50.0)
    stc = quad_corners(rng) @ R.T + [rng.uniform(-1, 1), rng.uniform(-1, 1), rng.uniform(2, 8)]
    shift = rng.normal(size=3)
    shift *= offset / np.linalg.norm(shift)

    def h(p: np.ndarray) -> np.ndarray:
        q = (p + shift) * scale
        # random positive homogeneous scale per corner: the same points
        w = 10.0 ** rng.uniform(-2, 2, (4, 1))
        return np.hstack([q, np.ones((4, 1))]) * w

    return LightSlab(Quad(h(uv), TEX), Quad(h(stc), TEX), (8, 8), (32, 32))


def inner_uvst(rng: np.random.Generator, n: int) -> np.ndarray:
    return rng.uniform(0.02, 0.98, (n, 4))


# -- ray -> uvst -> ray ---------------------------------------------------------------------------
def test_round_trip_projective_quads_within_1e_12_at_every_scale(record_error) -> None:
    """Bound: uvst -> ray -> uvst within 1e-12 (texture units) on random projective slabs
    scaled 1e-6 .. 1e6, from any point on the line (unconditioned corners gave 6e-11)."""
    worst = Worst()

    @PROPERTY
    @given(seed=SEEDS, e=EXPONENTS, lam=st.floats(-10, 10))
    def prop(seed: int, e: int, lam: float) -> None:
        slab = projective_slab(seed, scale=10.0**e)
        rng = np.random.default_rng(seed + 1)
        uvst = inner_uvst(rng, 200)
        o, d = slab.uvst_to_origin_dir(uvst)
        back, ok = slab.rays_to_uvst(o + lam * 10.0**e * d, d)
        assert ok.all()
        assert worst.observe(np.abs(back - uvst), (seed, e)) <= 1e-12

    with record_error.measure("projective slab round trip, scale 1e-6..1e6", 1e-12, worst):
        prop()


def test_round_trip_far_from_origin_within_1e_10(record_error) -> None:
    """Bound: a slab 1e4 of its own sizes away from the origin (e.g. 1 mm slab at 10 m)
    still round-trips within 1e-10: the error grows with offset/size (1e4) times eps."""
    worst = Worst()

    @few(20)
    @given(seed=SEEDS, e=EXPONENTS)
    def prop(seed: int, e: int) -> None:
        slab = projective_slab(seed, scale=10.0**e, offset=1e4)
        uvst = inner_uvst(np.random.default_rng(seed), 200)
        o, d = slab.uvst_to_origin_dir(uvst)
        back, ok = slab.rays_to_uvst(o, d)
        assert ok.all()
        assert worst.observe(np.abs(back - uvst)) <= 1e-10

    with record_error.measure("slab 1e4 sizes from the origin: round trip", 1e-10, worst):
        prop()


def test_homogeneous_rescaling_of_corners_changes_nothing_1e_12(record_error) -> None:
    """Bound: multiplying every corner by its own factor (1e-3 .. 1e3, either sign for
    finite corners) gives the same texture map: uvst of the same rays within 1e-12."""
    worst = Worst()

    @PROPERTY
    @given(seed=SEEDS)
    def prop(seed: int) -> None:
        rng = np.random.default_rng(seed)
        a = projective_slab(seed)
        k = 10.0 ** rng.uniform(-3, 3, (2, 4, 1)) * rng.choice([-1.0, 1.0], (2, 4, 1))
        b = LightSlab(Quad(a.uv.corners_xyzw * k[0], TEX), Quad(a.st.corners_xyzw * k[1], TEX),
                      a.uv_samples, a.st_samples)
        uvst = inner_uvst(rng, 100)
        o, d = a.uvst_to_origin_dir(uvst)
        ua, oka = a.rays_to_uvst(o, d)
        ub, okb = b.rays_to_uvst(o, d)
        assert oka.all() and okb.all()
        assert worst.observe(np.abs(ua - ub)) <= 1e-12

    with record_error.measure("per-corner homogeneous rescaling", 1e-12, worst):
        prop()


def infinite_quad(rng: np.random.Generator, sign: float) -> Quad:
    """Directions (x, y, 1) in a jittered +-0.3 cone, w = 0: a quad on the plane at
    infinity (sign -1: directions back towards the viewer)."""
    xy = np.array([[-0.3, 0.3], [0.3, 0.3], [0.3, -0.3], [-0.3, -0.3]])
    xy = xy + rng.uniform(-0.08, 0.08, (4, 2))
    X = np.column_stack([xy, np.ones(4), np.zeros(4)]) * sign
    return Quad(X * 10.0 ** rng.uniform(-3, 3, (4, 1)), TEX)


@pytest.mark.parametrize("which", ["uv", "st"])
def test_plane_at_infinity_round_trip_within_1e_12(record_error, which: str) -> None:
    """Bound: with uv or st on the plane at infinity (w = 0 corners of any magnitude), the
    finite plane at scale 1e-6 .. 1e6: uvst -> ray -> uvst within 1e-12."""
    worst = Worst()

    @PROPERTY
    @given(seed=SEEDS, e=EXPONENTS)
    def prop(seed: int, e: int) -> None:
        rng = np.random.default_rng(seed)
        s = 10.0**e
        fin = np.hstack([quad_corners(rng) * s, np.ones((4, 1))])
        if which == "st":
            slab = LightSlab(Quad(fin, TEX), infinite_quad(rng, 1.0), (8, 8), (32, 32))
        else:
            fin[:, 2] = 3 * s
            fin = fin[[1, 0, 3, 2]]  # keep the st quad facing the viewer
            slab = LightSlab(infinite_quad(rng, -1.0), Quad(fin, TEX), (8, 8), (32, 32))
        assert getattr(slab, which).at_infinity
        uvst = inner_uvst(rng, 200)
        o, d = slab.uvst_to_origin_dir(uvst)
        assert np.isfinite(o).all() and np.isfinite(d).all()
        back, ok = slab.rays_to_uvst(o, d)
        assert ok.all()
        assert worst.observe(np.abs(back - uvst)) <= 1e-12

    with record_error.measure(f"{which} plane at infinity round trip", 1e-12, worst):
        prop()


def test_both_planes_at_infinity_is_refused(record_error) -> None:
    """No rays: two quads at infinity are refused with a GeometryError saying so."""
    rng = np.random.default_rng(0)
    with record_error.refused("both planes at infinity", GeometryError, "cannot both lie at infinity"):
        LightSlab(infinite_quad(rng, 1.0), infinite_quad(rng, 1.0), (4, 4), (4, 4))


# -- grazing rays -----------------------------------------------------------------------------------
def test_rays_nearly_parallel_to_the_planes_stay_finite_and_invalid(record_error) -> None:
    """Rays at 1e-15 .. 1e-1 rad to both (random, projective) slab planes, from anywhere
    at scales 1e-6 .. 1e6: uvst always finite; they meet the planes far outside the quads,
    so none is valid."""

    @PROPERTY
    @given(seed=SEEDS, k=st.floats(1.0, 15.0), e=EXPONENTS)
    def prop(seed: int, k: float, e: int) -> None:
        s = 10.0**e
        slab = projective_slab(seed, scale=s)
        rng = np.random.default_rng(seed)
        n = slab.uv.plane[:3] / np.linalg.norm(slab.uv.plane[:3])
        t = np.cross(n, rng.normal(size=3))
        t /= np.linalg.norm(t)
        ang = 10.0**-k * rng.choice([-1.0, 1.0], 64)
        d = np.cos(ang)[:, None] * t + np.sin(ang)[:, None] * n
        o = rng.uniform(-3, 3, (64, 3)) * s
        uvst, ok = slab.rays_to_uvst(o, d)
        bad.observe((~np.isfinite(uvst)).sum())
        valid.observe(ok.sum())
        assert np.isfinite(uvst).all()
        assert not ok.any()

    bad, valid = Worst(), Worst()
    with record_error.measure("rays 1e-15..1e-1 rad to the planes: non-finite uvst", 0, bad, "values"), \
            record_error.measure("rays 1e-15..1e-1 rad to the planes: taken as valid", 0, valid, "rays"):
        prop()


def grazing_slab(alpha: float, s: float) -> LightSlab:
    """uv: the square [-1, 1]^2 in z = 0; st: a 2 x 2 square through (0, 0, 5) whose plane
    is tilted ``alpha`` rad from containing the z axis, so every line from the uv line
    x = 0 meets it at about ``alpha`` (sin of the angle = 5 sin(alpha) / length)."""
    sq = np.array([[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]])
    uv = np.column_stack([sq * s, np.zeros(4), np.ones(4)])
    e1 = np.array([0.0, 1.0, 0.0])
    e2 = np.array([-np.sin(alpha), 0.0, np.cos(alpha)])
    c = np.array([0.0, 0.0, 5.0])
    stc = np.array([c + a * e2 + b * e1 for a, b in sq]) * s
    return LightSlab(Quad(uv, TEX), Quad(np.column_stack([stc, np.ones(4)]), TEX), (8, 8), (32, 32))


def test_grazing_rays_round_trip_within_1e_9(record_error) -> None:
    """Bound: lines meeting the st quad at a grazing angle alpha (1e-1 .. 1e-8 rad), at
    scales 1e-6 .. 1e6: uvst -> ray -> uvst within 1e-12 texture units, all still valid.
    The homogeneous intersection does not amplify with 1/sin(alpha), and the quads'
    planes come from conditioned corners, so the scale does not enter either (before that
    conditioning: 1.7e-9 at 1e6)."""
    worst = Worst()

    @PROPERTY
    @given(k=st.floats(1.0, 8.0), e=EXPONENTS, seed=SEEDS)
    def prop(k: float, e: int, seed: int) -> None:
        slab = grazing_slab(10.0**-k, 10.0**e)
        rng = np.random.default_rng(seed)
        uvst = np.column_stack(
            [np.full(100, 0.5), rng.uniform(0.05, 0.95, (100, 3))]
        )  # u = 0.5: the uv line x = 0
        o, d = slab.uvst_to_origin_dir(uvst)
        back, ok = slab.rays_to_uvst(o + 2.0 * 10.0**e * d, d)
        assert ok.all()
        assert worst.observe(np.abs(back - uvst)) <= 1e-12

    with record_error.measure("grazing st plane (1e-8..1e-1 rad): round trip", 1e-12, worst):
        prop()


def test_rays_in_the_uv_plane_are_invalid_and_finite(record_error) -> None:
    """Rays lying exactly in the uv plane (direction in it, origin on it): no NaN, no
    valid line (the line meets the plane everywhere: no unique uv point)."""
    slab = projective_slab(7)
    X = slab.uv.tex_to_xyzw(np.random.default_rng(1).uniform(0.1, 0.9, (50, 2)))
    o = X[:, :3] / X[:, 3:]
    c = slab.uv.corners_xyzw
    d = c[1, :3] / c[1, 3] - c[0, :3] / c[0, 3]
    uvst, ok = slab.rays_to_uvst(o, np.broadcast_to(d, o.shape))
    record_error("rays in the uv plane: non-finite uvst", (~np.isfinite(uvst)).sum(), 0, "values")
    record_error("rays in the uv plane: taken as valid", ok.sum(), 0, "rays")


# -- cameras on a plane, at any scale -----------------------------------------------------------
def parallel_slab(s: float) -> LightSlab:
    sq = np.array([[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]])
    uv = np.column_stack([sq * s, np.zeros(4), np.ones(4)])
    st_ = np.column_stack([sq[[3, 2, 1, 0]] * s, np.full(4, 5 * s), np.ones(4)])
    return LightSlab(Quad(uv, TEX), Quad(st_, TEX), (8, 8), (64, 64))


@pytest.mark.parametrize("where", ["uv plane", "st plane", "between", "before uv"])
def test_camera_maps_match_direct_intersection_at_every_scale(record_error, where: str) -> None:
    """Bound: per-camera pixel maps (two projective maps per pixel, section 5) agree with
    direct ray-plane intersection within 1e-12 at scales 1e-6 .. 1e6, the camera anywhere
    including exactly on the uv or st plane. On the st plane (the boundary of culling) it
    sees nothing, or pixels whose lines pass through its own st point (1e-12); no NaN."""
    worst = Worst()
    z_of = {"uv plane": 0.0, "st plane": 5.0, "between": 2.5, "before uv": -2.0}

    @few(25)
    @given(e=EXPONENTS, x=st.floats(-0.8, 0.8), y=st.floats(-0.8, 0.8))
    def prop(e: int, x: float, y: float) -> None:
        s = 10.0**e
        slab = parallel_slab(s)
        eye = np.array([x, y, z_of[where]]) * s
        target = np.array([0.0, 0.0, 5.0 * s if where != "st plane" else 9.0 * s])
        cam = PinholeCamera(40, 40, 23.5, 23.5, 48, 48, look_at(eye, target))
        uvst, valid = camera_uvst(cam, slab)
        assert np.isfinite(uvst).all()
        if where == "st plane":
            # culled (the plane through the centre, up to rounding), or the pixels it
            # keeps name lines through the camera's own st point
            if valid.any():
                assert worst.observe(np.abs(uvst[valid][:, 2:] - [(x + 1) / 2, (1 - y) / 2])) <= 1e-12
            return
        d = cam.pixel_directions()
        ref, ok = slab.rays_to_uvst(np.broadcast_to(cam.centre, d.shape), d)
        both = valid & ok
        assert (valid == ok).mean() > 0.99
        if both.any():
            assert worst.observe(np.abs(ref[both] - uvst[both])) <= 1e-12
        if where == "uv plane" and both.any():  # every ray passes through the camera
            assert np.abs(uvst[both][:, :2] - [(x + 1) / 2, (y + 1) / 2]).max() <= 1e-12

    with record_error.measure(f"camera {where}: pixel maps vs intersection", 1e-12, worst):
        prop()
