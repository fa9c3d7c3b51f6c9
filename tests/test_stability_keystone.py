"""Stability of keystone reprojection (paper section 3.2): the st -> pixel homographies
compose and invert, the conditioned maps equal the plain homography, at 1e-6 .. 1e6 mm,
with the st plane at infinity or the camera in (or next to) the st plane.

Errors are in camera pixels unless stated; ``record_error`` keeps the worst for the table.
"""

from __future__ import annotations

import numpy as np
import pytest
from _stability import Worst, few
from hypothesis import given
from hypothesis import strategies as st

from lightslab.calibration import (
    KeystoneError,
    LensModel,
    build_keystone_map,
    st_to_pixel_homography,
)
from lightslab.lightfield import LightSlab, Quad, look_at

pytestmark = pytest.mark.stability

TEX = [[0, 0], [1, 0], [1, 1], [0, 1]]
LENS = LensModel.pinhole(600.0, 600.0, 319.5, 239.5, 640, 480)
SEEDS = st.integers(0, 2**32 - 1)
EXPONENTS = st.integers(-6, 6)


def slab_at(s: float, n: int = 48) -> LightSlab:
    """uv: the gantry plane z = 0 (1000 x 500 mm); st: a 250 mm square at z = 500 mm;
    everything times ``s``."""
    uv = np.array([[-500, 250, 0, 1], [500, 250, 0, 1], [500, -250, 0, 1], [-500, -250, 0, 1.0]])
    st_ = np.array([[-125, 125, 500, 1], [125, 125, 500, 1], [125, -125, 500, 1],
                    [-125, -125, 500, 1.0]])
    uv[:, :3] *= s
    st_[:, :3] *= s
    return LightSlab(Quad(uv, TEX), Quad(st_, TEX), (8, 8), (n, n))


def random_pose(rng: np.random.Generator, s: float, max_deg: float = 70.0) -> np.ndarray:
    """A camera up to ``max_deg`` off the st normal, 300..1500 mm from the st centre,
    looking at a point of the st quad."""
    ang = np.deg2rad(rng.uniform(0, max_deg))
    az = rng.uniform(0, 2 * np.pi)
    dist = rng.uniform(300, 1500)
    target = np.array([rng.uniform(-60, 60), rng.uniform(-60, 60), 500.0])
    eye = target - dist * np.array([np.sin(ang) * np.cos(az), np.sin(ang) * np.sin(az), np.cos(ang)])
    return look_at(eye * s, target * s, up=[0, 1, 0])


def st_points(slab: LightSlab, rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
    """``(index (n, 3) homogeneous (col, row, 1), world points (n, 4))``."""
    ns, nt = slab.st_samples
    icr = np.column_stack([rng.uniform(-0.5, ns - 0.5, n), rng.uniform(-0.5, nt - 0.5, n)])
    X = slab.st.tex_to_xyzw(slab.index_to_st(icr))
    return np.column_stack([icr, np.ones(n)]), X


def project(T_world_cam: np.ndarray, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    p = X @ np.linalg.inv(T_world_cam)[:3, :].T
    return LENS.project(p), p[:, 2]


def dehom(h: np.ndarray) -> np.ndarray:
    return h[:, :2] / h[:, 2:3]


def test_homographies_compose_and_invert_within_1e_9_px(record_error) -> None:
    """Bound: for two cameras a, b at 1e-6 .. 1e6 mm, ``H_b @ inv(H_a)`` maps camera a's
    pixel of an st point to camera b's within 1e-9 px (checked against projecting the 3D
    point), and ``inv(H_a)`` takes the pixel back to its st index within 1e-10 cells."""
    worst_px, worst_idx = Worst(), Worst()

    @few(30)
    @given(seed=SEEDS, e=EXPONENTS)
    def prop(seed: int, e: int) -> None:
        s = 10.0**e
        rng = np.random.default_rng(seed)
        slab = slab_at(s)
        Ta, Tb = random_pose(rng, s), random_pose(rng, s)
        Ha = st_to_pixel_homography(slab, Ta, LENS.K)
        Hb = st_to_pixel_homography(slab, Tb, LENS.K)
        idx, X = st_points(slab, rng, 200)
        qa, za = project(Ta, X)
        qb, zb = project(Tb, X)
        keep = (za > 0) & (zb > 0)
        ha = np.column_stack([qa, np.ones(len(qa))])[keep]
        err_b = np.abs(dehom(ha @ (Hb @ np.linalg.inv(Ha)).T) - qb[keep])
        err_i = np.abs(dehom(ha @ np.linalg.inv(Ha).T) - idx[keep, :2])
        assert worst_px.observe(err_b) <= 1e-9
        assert worst_idx.observe(err_i) <= 1e-10

    with record_error.measure("H_b inv(H_a): pixel a -> pixel b", 1e-9, worst_px, "px"):
        prop()
    record_error("inv(H): pixel -> st index", worst_idx.value, 1e-10, "cells")


def test_conditioned_map_equals_the_homography_within_1e_9_px(record_error) -> None:
    """Bound: the keystone map (conditioned factors, float64) equals the plain homography
    ``H @ (col, row, 1)`` on every valid sample within 1e-9 px, poses up to 80 degrees
    off the st normal, at 1e-6 .. 1e6 mm; the map is the same at every scale (1e-9 px)."""
    worst, worst_scale = Worst(), Worst()

    @few(30)
    @given(seed=SEEDS, e=EXPONENTS)
    def prop(seed: int, e: int) -> None:
        s = 10.0**e
        rng = np.random.default_rng(seed)
        slab = slab_at(s)
        T = random_pose(rng, s, max_deg=80.0)
        try:
            km = build_keystone_map(slab, T, LENS)
        except KeystoneError as exc:
            assert "sees none of the st plane" in str(exc)
            return
        assert np.isfinite(km.map_xy).all()
        H = st_to_pixel_homography(slab, T, LENS.K)
        ns, nt = slab.st_samples
        rows, cols = np.mgrid[0:nt, 0:ns]
        idx = np.stack([cols, rows, np.ones_like(cols)], -1).reshape(-1, 3).astype(float)
        q = dehom(idx @ H.T).reshape(nt, ns, 2)
        assert worst.observe(np.abs(q - km.map_xy)[km.valid]) <= 1e-9
        T1 = T.copy()
        T1[:3, 3] /= s
        km1 = build_keystone_map(slab_at(1.0), T1, LENS)
        assert (km1.valid == km.valid).mean() > 0.999
        both = km1.valid & km.valid
        assert worst_scale.observe(np.abs(km1.map_xy - km.map_xy)[both]) <= 1e-9

    with record_error.measure("keystone map vs plain homography", 1e-9, worst, "px"):
        prop()
    record_error("keystone map: scale 1e-6..1e6 against 1", worst_scale.value, 1e-9, "px")


def test_st_plane_at_infinity_map_ignores_camera_position(record_error) -> None:
    """Bound: with the st quad on the plane at infinity (directions, w = 0) the map
    depends on the camera's rotation only: moving it by up to 1e6 mm changes no sample
    position by more than 1e-9 px."""
    inf = np.array([[-0.3, 0.3, 1, 0], [0.3, 0.3, 1, 0], [0.3, -0.3, 1, 0], [-0.3, -0.3, 1, 0.0]])
    uv = np.array([[-500, 250, 0, 1], [500, 250, 0, 1], [500, -250, 0, 1], [-500, -250, 0, 1.0]])
    slab = LightSlab(Quad(uv, TEX), Quad(inf, TEX), (8, 8), (48, 48))
    worst = Worst()

    @few(25)
    @given(seed=SEEDS, e=EXPONENTS)
    def prop(seed: int, e: int) -> None:
        rng = np.random.default_rng(seed)
        T0 = look_at([0.0, 0.0, 0.0], [rng.uniform(-0.2, 0.2), rng.uniform(-0.2, 0.2), 1.0],
                     up=[0, 1, 0])
        T1 = T0.copy()
        T1[:3, 3] = rng.normal(size=3) * 10.0**e
        a, b = build_keystone_map(slab, T0, LENS), build_keystone_map(slab, T1, LENS)
        assert (a.valid == b.valid).all()
        assert worst.observe(np.abs(a.map_xy - b.map_xy)[a.valid]) <= 1e-9

    with record_error.measure("st at infinity: map vs camera translation", 1e-9, worst, "px"):
        prop()


def test_camera_in_the_st_plane_is_refused(record_error) -> None:
    """A centre of projection exactly in the st plane sees it edge-on (the homography has
    rank 2, every sample on one image line): refused with a KeystoneError that says so,
    at every scale."""
    for e in (-6, 0, 6):
        s = 10.0**e
        T = look_at(np.array([0.0, -300.0, 500.0]) * s, np.array([0.0, 0.0, 500.0]) * s,
                    up=[0, 0, -1])
        with record_error.refused(f"camera in the st plane, scale 1e{e}", KeystoneError,
                                  r"lies in the st plane.*edge-on"):
            build_keystone_map(slab_at(s), T, LENS)


@pytest.mark.parametrize("k", [9, 6, 3])
def test_camera_next_to_the_st_plane_maps_exactly(record_error, k: int) -> None:
    """Bound: a camera 10^-k of its distance off the st plane (nearly edge-on, still a
    proper homography): finite maps, every valid sample where projecting its st point
    puts it, within 1e-9 px."""
    T = look_at([0.0, -300.0, 500.0 - 300.0 * 10.0**-k], [0.0, 0.0, 500.0], up=[0, 0, -1])
    slab = slab_at(1.0)
    km = build_keystone_map(slab, T, LENS)
    assert np.isfinite(km.map_xy).all() and km.valid.any()
    ns, nt = slab.st_samples
    rows, cols = np.mgrid[0:nt, 0:ns]
    X = slab.st.tex_to_xyzw(slab.index_to_st(np.stack([cols, rows], -1).astype(float)))
    q, z = project(T, X.reshape(-1, 4))
    assert (z.reshape(nt, ns)[km.valid] > 0).all()
    err = np.abs(q.reshape(nt, ns, 2) - km.map_xy)[km.valid]
    record_error(f"camera 1e-{k} off the st plane: map vs projection", float(err.max()), 1e-9,
                 "px")


def test_non_finite_pose_is_refused(record_error) -> None:
    """A NaN in T_world_cam is refused with a KeystoneError naming the matrix."""
    T = np.eye(4)
    T[0, 3] = np.nan
    with record_error.refused("NaN in T_world_cam", KeystoneError, "finite 4x4"):
        build_keystone_map(slab_at(1.0), T, LENS)
