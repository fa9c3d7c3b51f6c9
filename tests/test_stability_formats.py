"""Stability of the file formats: lightpack ``.lid`` and Stanford archive round trips keep
every sample and every sample's ray, for projective quads, planes at infinity and
1e-6 .. 1e6 scales (floats are written in shortest round-trip form).
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np
import pytest
from _stability import Worst, few
from hypothesis import given
from hypothesis import strategies as st
from test_stability_geometry import infinite_quad, projective_slab

from lightslab.lightfield import LightField, LightSlab, Quad
from lightslab.lightfield.formats import (
    read_lightpack,
    read_stanford,
    stanford_slab,
    write_lightpack,
    write_stanford,
)

pytestmark = pytest.mark.stability

TEX = [[0, 0], [1, 0], [1, 1], [0, 1]]


def sample_points(slab: LightSlab) -> tuple[np.ndarray, np.ndarray]:
    """Homogeneous uv and st points (unit 4-vectors, w >= 0) of every sample centre."""
    nu, nv = slab.uv_samples
    ns, nt = slab.st_samples
    iu, iv = np.meshgrid(np.arange(nu), np.arange(nv))
    c, r = np.meshgrid(np.arange(ns), np.arange(nt))
    uv = slab.uv.tex_to_xyzw(slab.index_to_uv(np.stack([iu, iv], -1).reshape(-1, 2)))
    st_ = slab.st.tex_to_xyzw(slab.index_to_st(np.stack([c, r], -1).reshape(-1, 2)))
    return tuple(p / np.linalg.norm(p, axis=1, keepdims=True) for p in (uv, st_))  # type: ignore[return-value]


def ray_error(a: LightSlab, b: LightSlab) -> float:
    """Largest difference of the samples' homogeneous uv/st points (unit vectors, so it is
    relative to the slab's scale, and defined for points at infinity)."""
    return max(float(np.abs(p - q).max()) for p, q in zip(sample_points(a), sample_points(b),
                                                        strict=True))


def random_slab(seed: int, e: int, kind: str, uv_centres: str, st_centres: str) -> LightSlab:
    base = projective_slab(seed, scale=10.0**e)
    uv, st_ = base.uv, base.st
    if kind == "st at infinity":
        st_ = infinite_quad(np.random.default_rng(seed), 1.0)
    rng = np.random.default_rng(seed)
    nuv = (int(rng.integers(2, 4)), int(rng.integers(2, 4)))
    nst = (int(rng.integers(2, 7)), int(rng.integers(2, 7)))
    return LightSlab(uv, st_, nuv, nst, uv_centres, st_centres, name=f"s{seed}")  # type: ignore[arg-type]


def test_lightpack_round_trip_keeps_samples_and_rays(record_error) -> None:
    """Bound: write_lightpack -> read_lightpack gives the same samples (bit for bit) and
    every sample's uv and st points within 1e-12 relative, for projective quads at
    1e-6 .. 1e6, st at infinity, and cell-centred uv / corner st samples (which the writer
    re-cuts to lightpack's conventions)."""
    worst = Worst()

    @few(20)
    @given(seed=st.integers(0, 2**32 - 1), e=st.integers(-6, 6),
           kind=st.sampled_from(["finite", "st at infinity"]),
           uv_c=st.sampled_from(["corner", "cell"]), st_c=st.sampled_from(["cell", "corner"]),
           fmt=st.sampled_from(["tif", "png"]))
    def prop(seed: int, e: int, kind: str, uv_c: str, st_c: str, fmt: str) -> None:
        slab = random_slab(seed, e, kind, uv_c, st_c)
        rng = np.random.default_rng(seed)
        samples = rng.integers(0, 256, (*slab.shape, 3), dtype=np.uint8)
        lf = LightField([slab], [samples])
        with tempfile.TemporaryDirectory() as d:
            lid = write_lightpack(lf, Path(d), image_format=fmt, progress=False)
            back = read_lightpack(lid, progress=False)
        assert np.array_equal(np.asarray(back.samples[0]), samples)
        assert worst.observe(ray_error(slab, back.slabs[0]), (seed, e, kind)) <= 1e-12

    with record_error.measure("lightpack .lid round trip: sample rays", 1e-12, worst):
        prop()


def test_stanford_round_trip_is_exact(record_error) -> None:
    """Bound: write_stanford (png) -> read_stanford: the same samples bit for bit and the
    documented invented geometry (stanford_slab) exactly (0), single rows/columns too."""
    worst = Worst()

    @few(15)
    @given(nu=st.integers(1, 4), nv=st.integers(1, 4), ns=st.integers(1, 9),
           nt=st.integers(1, 9), seed=st.integers(0, 1000))
    def prop(nu: int, nv: int, ns: int, nt: int, seed: int) -> None:
        slab = stanford_slab(nu, nv, ns, nt)
        samples = np.random.default_rng(seed).integers(0, 256, (nv, nu, nt, ns, 3), np.uint8)
        with tempfile.TemporaryDirectory() as d:
            write_stanford(LightField([slab], [samples]), Path(d), progress=False)
            back = read_stanford(Path(d), progress=False)
        assert np.array_equal(np.asarray(back.samples[0]), samples)
        b = back.slabs[0]
        err = max(float(np.abs(b.uv.corners_xyzw - slab.uv.corners_xyzw).max()),
                  float(np.abs(b.st.corners_xyzw - slab.st.corners_xyzw).max()))
        assert (b.uv_samples, b.st_samples) == (slab.uv_samples, slab.st_samples)
        assert worst.observe(err) <= 0

    with record_error.measure("Stanford archive round trip: geometry", 0.0, worst):
        prop()


def test_lid_floats_read_back_bit_for_bit(record_error) -> None:
    """Bound: corners written by write_lightpack at 1e-6 .. 1e6 (and subnormal-free odd
    values) read back exactly: 0 difference, shortest round-trip float text."""
    worst = Worst()
    for e in range(-6, 7):
        rng = np.random.default_rng(e + 100)
        c = np.array([[-1, -1, 0, 1], [1, -1, 0, 1], [1, 1, 0, 1], [-1, 1, 0, 1.0]])
        c[:, :2] += rng.uniform(-0.3, 0.3, (4, 2))
        c[:, :3] *= 10.0**e * np.pi
        s = c.copy()
        s[:, 2] = 3.0 * 10.0**e * np.e
        slab = LightSlab(Quad(c, TEX), Quad(s[[1, 0, 3, 2]], TEX), (2, 2), (3, 3))
        lf = LightField([slab], [np.zeros((2, 2, 3, 3, 3), np.uint8)])
        with tempfile.TemporaryDirectory() as d:
            back = read_lightpack(write_lightpack(lf, Path(d), progress=False), progress=False)
        b = back.slabs[0]
        worst.observe(np.abs(b.uv.corners_xyzw - slab.uv.corners_xyzw))
        worst.observe(np.abs(b.st.corners_xyzw - slab.st.corners_xyzw))
    record_error(".lid corner text round trip", worst.value, 0.0)
