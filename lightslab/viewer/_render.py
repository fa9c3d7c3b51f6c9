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
    PinholeCamera,
    SampleSource,
    as_source,
    slab_pixel_map,
    tagged_src,
)

from . import _kernels as kn

Mode = Literal["nearest", "uv", "uvst"]
MODES: dict[str, int] = {"nearest": 0, "uv": 1, "uvst": 2}


class RenderError(ValueError):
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
    row[kn.P_SIGMA : kn.P_SIGMA + 2] = slab.disparity_signs()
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
) -> RenderResult:
    """Like :func:`render_camera`, also returning which slab covered each pixel."""
    mode_id = _mode_id(mode)
    _check(disparity, aperture)
    source = as_source(lf)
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
    )
    return RenderResult(out, coverage)


def render_camera(
    lf: LightField | SampleSource,
    camera: PinholeCamera,
    mode: Mode | str = "uvst",
    disparity: float = 0.0,
    aperture: int = 1,
    background_rgb: tuple[int, int, int] | None = None,
) -> NDArray[np.uint8]:
    """Render the (H, W, 3) uint8 view of a pinhole camera.

    Slabs are drawn in turn; back-facing slabs are culled; where no slab covers a pixel it
    gets the background colour. Never NaN, never a crash, whatever the pose.
    """
    return render_camera_full(lf, camera, mode, disparity, aperture, background_rgb).image


def render_uv_view(
    lf: LightField | SampleSource,
    row: float,
    col: float,
    slab: int = 0,
    mode: Mode | str = "uvst",
    disparity: float = 0.0,
    aperture: int = 1,
) -> NDArray[np.uint8]:
    """The view of a virtual camera on slab ``slab``'s uv plane at fractional grid position
    (row ``row`` = iv, column ``col`` = iu), sampled on that slab's st grid: (NT, NS, 3)."""
    mode_id = _mode_id(mode)
    _check(disparity, aperture)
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
    )
    return out
