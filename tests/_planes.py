"""The analytic two-plane test scene shared by the renderer's and the depth tests: a slab
with uv at z = 0 and st at z = ST_Z (both quads half-size 1), a textured plane partly in
front of the st plane (z = 3.2) and one behind it (z = 5.5), and PSNR over uint8 images."""

from __future__ import annotations

import numpy as np

from lightslab.lightfield import AnalyticScene, LightSlab, Quad

TEX = [[0, 0], [1, 0], [1, 1], [0, 1]]
ST_Z = 4.0
FRONT_Z, BACK_Z = 3.2, 5.5
FRONT_HALF = (0.45, 0.6)
FRONT_X = 0.3


def psnr(a: np.ndarray, b: np.ndarray) -> float:
    mse = float(np.mean((a.astype(float) - b.astype(float)) ** 2))
    return float("inf") if mse == 0 else 10 * np.log10(255**2 / mse)


def slab_pair(n_uv: int, n_st: int) -> LightSlab:
    """uv at z = 0 (half 1), st at z = ST_Z (half 1), image rows along +y."""
    uv = Quad([[-1, -1, 0, 1], [1, -1, 0, 1], [1, 1, 0, 1], [-1, 1, 0, 1]], TEX)
    st = Quad([[-1, 1, ST_Z, 1], [1, 1, ST_Z, 1], [1, -1, ST_Z, 1], [-1, -1, ST_Z, 1]], TEX)
    return LightSlab(uv, st, (n_uv, n_uv), (n_st, n_st))


def planes_scene() -> AnalyticScene:
    """Textured planes at known depths: one in front of, one behind the st plane."""
    return (
        AnalyticScene(background_rgb=(20.0, 30.0, 40.0))
        .add_plane([FRONT_X, 0, FRONT_Z], [1, 0, 0], [0, 1, 0], FRONT_HALF, freq=1.5, seed=3)
        .add_plane([0, 0, BACK_Z], [1, 0, 0], [0, 1, 0], (5, 5), freq=1.2, seed=4)
    )
