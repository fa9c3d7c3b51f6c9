"""A plain vectorised-numpy renderer: the baseline the compiled kernel is measured against,
and an independent float64 implementation for tests. Same conventions as ``_render``."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from lightslab.lightfield import LightField, PinholeCamera, camera_uvst

from ._render import MODES, RenderError


def _margins(tex: NDArray[np.float64], edges: NDArray[np.float64]) -> NDArray[np.float64]:
    d = tex[..., 0, None] * edges[:, 0] + tex[..., 1, None] * edges[:, 1] + edges[:, 2]
    return d.min(axis=-1)


def render_camera_numpy(lf: LightField, camera: PinholeCamera, mode: str = "uvst") -> NDArray[np.uint8]:
    """Pinhole aperture, focal plane on st; float64 weights throughout."""
    if mode not in MODES:
        raise RenderError(f"unknown mode {mode!r}")
    if mode == "depth":  # the reference checks the paper's modes only
        raise RenderError("the numpy reference renders nearest, uv and uvst, not depth")
    H, W = camera.height, camera.width
    best = np.full((H, W), -1, dtype=np.int64)
    best_m = np.full((H, W), -np.inf)
    coords = np.zeros((H, W, 4))
    for k, slab in enumerate(lf.slabs):
        uvst, valid = camera_uvst(camera, slab)
        m = np.minimum(_margins(uvst[..., :2], slab.uv.tex_edges), _margins(uvst[..., 2:], slab.st.tex_edges))
        take = valid & (m > best_m)
        best[take] = k
        best_m[take] = m[take]
        iuv = slab.uv_to_index(uvst[..., :2])
        icr = slab.st_to_index(uvst[..., 2:])
        coords[take] = np.concatenate([iuv, icr], axis=-1)[take]
    out = np.empty((H, W, 3), dtype=np.float64)
    out[:] = lf.background_rgb
    for k, slab in enumerate(lf.slabs):
        sel = best == k
        if not sel.any():
            continue
        nv, nu, nt, ns = slab.shape
        samples = lf.sample_array(k)
        fu, fv, fc, fr = (coords[sel][:, i] for i in range(4))
        if mode == "nearest":
            iu = np.clip(np.floor(fu + 0.5), 0, nu - 1).astype(np.int64)
            iv = np.clip(np.floor(fv + 0.5), 0, nv - 1).astype(np.int64)
            c = np.clip(np.floor(fc + 0.5), 0, ns - 1).astype(np.int64)
            r = np.clip(np.floor(fr + 0.5), 0, nt - 1).astype(np.int64)
            out[sel] = samples[iv, iu, r, c]
            continue
        acc = np.zeros((fu.size, 3))
        u0, v0 = np.floor(fu), np.floor(fv)
        wu, wv = fu - u0, fv - v0
        c0, r0 = np.floor(fc), np.floor(fr)
        ws, wt = fc - c0, fr - r0
        for dv in (0, 1):
            iv = np.clip(v0 + dv, 0, nv - 1).astype(np.int64)
            wy = wv if dv else 1 - wv
            for du in (0, 1):
                iu = np.clip(u0 + du, 0, nu - 1).astype(np.int64)
                w_uv = wy * (wu if du else 1 - wu)
                if mode == "uv":
                    c = np.clip(np.floor(fc + 0.5), 0, ns - 1).astype(np.int64)
                    r = np.clip(np.floor(fr + 0.5), 0, nt - 1).astype(np.int64)
                    acc += w_uv[:, None] * samples[iv, iu, r, c]
                    continue
                for dr in (0, 1):
                    r = np.clip(r0 + dr, 0, nt - 1).astype(np.int64)
                    wr = wt if dr else 1 - wt
                    for dc in (0, 1):
                        c = np.clip(c0 + dc, 0, ns - 1).astype(np.int64)
                        w = w_uv * wr * (ws if dc else 1 - ws)
                        acc += w[:, None] * samples[iv, iu, r, c]
        out[sel] = acc
    return np.clip(np.rint(out), 0, 255).astype(np.uint8)
