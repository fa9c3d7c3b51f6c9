"""Real-time resampling of light slabs on the CPU (paper section 5).

Step 1 (line parameters) uses the per-camera projective maps of
:func:`lightslab.lightfield.slab_pixel_map`; step 2 (resampling) runs in
:mod:`lightslab.viewer._kernels`. Output pixel ``(x, y) = (0, 0)`` is the centre of the top-left
pixel, as for :class:`~lightslab.lightfield.PinholeCamera`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from lightslab.lightfield import (
    LightField,
    LightSlab,
    LightslabError,
    PinholeCamera,
    SampleSource,
    SlabDepth,
    as_source,
    slab_pixel_map,
    tagged_src,
)

from . import _kernels as kn

Mode = Literal["nearest", "uv", "uvst", "depth"]
MODES: dict[str, int] = {"nearest": 0, "uv": 1, "uvst": 2, "depth": 3}
MODE_DEPTH = MODES["depth"]


class RenderError(LightslabError, ValueError):
    """Bad renderer arguments."""


def _mode_id(mode: str) -> int:
    try:
        return MODES[mode]
    except KeyError:
        raise RenderError(f"unknown mode {mode!r}; choose one of {', '.join(MODES)}") from None


def _check(disparity: float, aperture: int) -> None:
    if not np.isfinite(disparity):
        raise RenderError("disparity must be finite")
    if int(aperture) != aperture or aperture < 1:
        raise RenderError(f"aperture must be a positive integer, got {aperture}")


def _check_depth_mode(mode_id: int, aperture: int) -> None:
    if mode_id == MODE_DEPTH and aperture != 1:
        raise RenderError(f"mode depth renders a pinhole view: aperture must be 1, got {aperture}")


def _static_params(slab: LightSlab) -> NDArray[np.float64]:
    """Camera-independent kernel parameters; computed once per slab (slabs are frozen)."""
    cached = slab.__dict__.get("_kernel_static_row")
    if cached is not None:
        return cached
    row = np.zeros(kn.P_WIDTH)
    (su, ou), (sv, ov) = slab.uv_index_affine()
    (ss, os_), (st, ot) = slab.st_index_affine()
    row[kn.P_UVAFF : kn.P_UVAFF + 4] = (su, ou, sv, ov)
    row[kn.P_STAFF : kn.P_STAFF + 4] = (ss, os_, st, ot)
    row[kn.P_SIGMA : kn.P_SIGMA + 2] = slab.disparity_steps()
    nv, nu, nt, ns = slab.shape
    row[kn.P_N : kn.P_N + 4] = (nu, nv, ns, nt)
    row.flags.writeable = False
    object.__setattr__(slab, "_kernel_static_row", row)
    return row


def _index_map(A: NDArray[np.float64], aff: NDArray[np.float64]) -> NDArray[np.float64]:
    sa, oa, sb, ob = aff
    out = A.copy()
    out[0] = sa * A[0] + oa * A[2]
    out[1] = sb * A[1] + ob * A[2]
    return out.reshape(-1)


def slab_params(slabs: list[LightSlab], camera: PinholeCamera | None) -> NDArray[np.float64]:
    """(K, P_WIDTH) kernel parameters; camera-dependent rows are zero without a camera."""
    P = np.zeros((len(slabs), kn.P_WIDTH))
    for k, slab in enumerate(slabs):
        P[k] = _static_params(slab)
        if camera is not None:
            m = slab_pixel_map(camera, slab)
            # Rows 0-1 go straight to continuous sample indices: index = tex * scale + off
            # is folded into the projective map (row' = scale * row + off * row2).
            P[k, kn.P_AUV : kn.P_AUV + 9] = _index_map(m.A_uv, P[k, kn.P_UVAFF : kn.P_UVAFF + 4])
            P[k, kn.P_AST : kn.P_AST + 9] = _index_map(m.A_st, P[k, kn.P_STAFF : kn.P_STAFF + 4])
            P[k, kn.P_G : kn.P_G + 3] = m.g
            # Edge lines composed with the pixel maps: e . (u, v, 1) * h_uv[2], linear in p.
            P[k, kn.P_EUV : kn.P_EUV + 12] = (slab.uv.tex_edges @ m.A_uv).reshape(-1)
            P[k, kn.P_EST : kn.P_EST + 12] = (slab.st.tex_edges @ m.A_st).reshape(-1)
            P[k, kn.P_AST_SIGN] = m.a_st
            P[k, kn.P_CULLED] = 1.0 if m.culled else 0.0
    return P


DepthArg = list[SlabDepth | None] | SlabDepth | None
_NO_DEPTH = (np.zeros((1, 2), np.float32), np.zeros((1, 2), np.int64))


def _packed_depth(d: SlabDepth) -> NDArray[np.float32]:
    """(N, 2) float32 (disparity, confidence) of one slab, packed once per SlabDepth."""
    cached = d.__dict__.get("_kernel_packed")
    if cached is None:
        cached = np.stack([d.disparity.reshape(-1), d.confidence.reshape(-1)], axis=1).astype(np.float32)
        object.__setattr__(d, "_kernel_packed", cached)
    return cached


_DepthEntry = tuple[list[SlabDepth | None], NDArray[np.float32], NDArray[np.int64]]
_DEPTH_CACHE: dict[tuple[int, ...], _DepthEntry] = {}


def depth_buffers(
    lf: LightField | SampleSource, slabs: list[LightSlab], depth: DepthArg, mode_id: int
) -> tuple[NDArray[np.float32], NDArray[np.int64]]:
    """Kernel depth arrays ``(dbuf, dmeta)`` (layout in ``_kernels``) for mode ``depth``.

    ``depth`` defaults to ``lf.depth``; a lone :class:`SlabDepth` is slab 0's. Other modes get
    a dummy pair (never read).
    """
    if mode_id != MODE_DEPTH:
        return _NO_DEPTH
    if depth is None:
        depth = getattr(lf, "depth", None)
    if isinstance(depth, SlabDepth):
        depth = [depth]
    if depth is None or all(d is None for d in depth):
        raise RenderError(
            "mode depth needs per-sample depth: none is attached to this light field "
            "(run `lightslab depth LF` or pass depth=estimate_depth(lf))"
        )
    if len(depth) > len(slabs):
        raise RenderError(f"depth given for {len(depth)} slabs, the light field has {len(slabs)}")
    per = list(depth) + [None] * (len(slabs) - len(depth))
    for k, (d, s) in enumerate(zip(per, slabs, strict=True)):
        if d is not None and d.disparity.shape != s.shape:
            raise RenderError(f"depth of slab {k} has shape {d.disparity.shape}, the slab {s.shape}")
    key = tuple(id(d) for d in per)
    hit = _DEPTH_CACHE.get(key)
    if hit is not None and all(a is b for a, b in zip(hit[0], per, strict=True)):
        return hit[1], hit[2]
    dmeta = np.zeros((len(slabs), 2), np.int64)
    parts = []
    off = 0
    for k, d in enumerate(per):
        if d is None:
            continue
        buf = _packed_depth(d)
        dmeta[k] = (off, 1)
        parts.append(buf)
        off += buf.shape[0]
    dbuf = parts[0] if len(parts) == 1 else np.ascontiguousarray(np.concatenate(parts))
    _DEPTH_CACHE.clear()  # one entry: the depth of the field being viewed
    _DEPTH_CACHE[key] = (per, dbuf, dmeta)
    return dbuf, dmeta


def _raise_missing(missing: NDArray[np.int64]) -> None:
    ks = np.flatnonzero(missing)
    if ks.size:
        raise RenderError(
            f"mode depth drew slab(s) {', '.join(map(str, ks.tolist()))} that have no depth "
            "(estimate it with estimate_depth or `lightslab depth`)"
        )


@dataclass
class RenderResult:
    image: NDArray[np.uint8]
    coverage: NDArray[np.int32]


def render_camera_full(
    lf: LightField | SampleSource,
    camera: PinholeCamera,
    mode: Mode | str = "uvst",
    disparity: float = 0.0,
    aperture: int = 1,
    background_rgb: tuple[int, int, int] | None = None,
    depth: DepthArg = None,
) -> RenderResult:
    """Like :func:`render_camera`, also returning which slab covered each pixel."""
    mode_id = _mode_id(mode)
    _check(disparity, aperture)
    _check_depth_mode(mode_id, aperture)
    source = as_source(lf)
    dbuf, dmeta = depth_buffers(lf, source.slabs, depth, mode_id)
    missing = np.zeros(len(source.slabs), np.int64)
    P = slab_params(source.slabs, camera)
    out = np.empty((camera.height, camera.width, 3), dtype=np.uint8)
    coverage = np.empty((camera.height, camera.width), dtype=np.int32)
    bg = np.asarray(background_rgb or source.background_rgb, dtype=np.uint8)
    kn.render_camera_kernel(
        tagged_src(source),
        P,
        out,
        mode_id,
        float(disparity),
        int(aperture),
        bg,
        coverage,
        dbuf,
        dmeta,
        missing,
    )
    _raise_missing(missing)
    return RenderResult(out, coverage)


def render_uv_view(
    lf: LightField | SampleSource,
    row: float,
    col: float,
    slab: int = 0,
    mode: Mode | str = "uvst",
    disparity: float = 0.0,
    aperture: int = 1,
    depth: DepthArg = None,
) -> NDArray[np.uint8]:
    """The view of a virtual camera on slab ``slab``'s uv plane at fractional grid position
    (row ``row`` = iv, column ``col`` = iu), sampled on that slab's st grid: (NT, NS, 3).
    Mode ``depth`` and ``depth`` as for :func:`render_camera`."""
    mode_id = _mode_id(mode)
    _check(disparity, aperture)
    _check_depth_mode(mode_id, aperture)
    source = as_source(lf)
    if not 0 <= slab < len(source.slabs):
        raise RenderError(f"slab {slab} out of range (light field has {len(source.slabs)})")
    s = source.slabs[slab]
    nv, nu, nt, ns = s.shape
    if not (-0.5 <= row <= nv - 0.5 and -0.5 <= col <= nu - 0.5):
        raise RenderError(
            f"uv position (row {row}, col {col}) is outside slab {slab}'s grid "
            f"(rows 0..{nv - 1}, cols 0..{nu - 1})"
        )
    dbuf, dmeta = depth_buffers(lf, source.slabs, depth, mode_id)
    if mode_id == MODE_DEPTH and (slab >= dmeta.shape[0] or dmeta[slab, 1] == 0):
        _raise_missing(np.eye(1, len(source.slabs), slab, dtype=np.int64)[0])
    missing = np.zeros(len(source.slabs), np.int64)
    P = slab_params(source.slabs, None)
    out = np.empty((nt, ns, 3), dtype=np.uint8)
    kn.render_grid_kernel(
        tagged_src(source),
        P,
        slab,
        float(col),
        float(row),
        out,
        mode_id,
        float(disparity),
        int(aperture),
        dbuf,
        dmeta,
        missing,
    )
    return out
