"""A 4D mipmap: prefiltered levels over u, v, s and t, picked per pixel from the ray footprint.

The paper (section 3.2) prefilters the light field with a 4D low-pass filter so that views
do not alias, and (section 5) proposes "a 4D variation of the standard mipmapping algorithm
[Williams83]" for views in which the light field appears small. This module builds that
pyramid and renders through it.

Levels
------
Level ``(a, b)`` has its uv grid reduced ``a`` times and its st grid ``b`` times, each time
to about half the samples (separable: uv and st levels combine freely). The slabs keep their
quadrilaterals, only the sample counts change, with the same sample-centre conventions:

* a ``cell``-centred axis of ``n`` samples (st by default) goes to ``ceil(n / 2)``;
* a ``corner``-centred axis (uv by default: first and last samples on the edges) goes to
  ``ceil((n - 1) / 2) + 1`` samples, and stops at 2.

Each coarse sample is the **box** (area) average of the fine samples: every sample owns the
interval of texture space around its centre one sample spacing wide, and a coarse sample
averages the fine ones in proportion to how much of its interval they cover (rows
normalised, so edges are not darkened). For a factor of exactly 2 that is the 2 x 2 box on
``cell`` axes and the ``[1/4, 1/2, 1/4]`` tent on ``corner`` axes; in uv it is the paper's
aperture prefilter (a square aperture as wide as the coarse uv spacing, focused on st).

Level selection
---------------
For every output pixel, from the projective pixel-to-slab maps (``slab_pixel_map``), the
footprint on each plane is the longer of the two pixel steps (x + 1 and y + 1) measured in
level-0 sample indices, ``|d idx / dx|`` and ``|d idx / dy|`` (the st footprint comes from
neighbouring pixels' st coordinates, the uv footprint from their uv coordinates). The
fractional level on each plane is where that footprint, times ``2**LOD_BIAS``, falls among
the levels' sample spacings (``log2``-linear between them; below 1 sample: level 0, no
prefilter); the pixel
blends the 2 x 2 nearest (uv, st) levels bilinearly in those fractions. Only levels some
pixel needs are rendered, each with the ordinary kernels. A magnified view therefore costs
one render plus the footprint; a minified one one render per level it touches.

Stored alongside a store (``LightFieldStore.write_mipmap``): :func:`save_mipmap`,
:func:`open_mipmap` (levels read, and checked, when first used).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from lightslab.lightfield import (
    LightField,
    LightFieldStore,
    LightSlab,
    PinholeCamera,
    SampleSource,
    axis_affine,
    slab_pixel_map,
)

from ._render import RenderError, RenderResult, render_camera_full

MIPMAP_FILTER = "box"
#: Added to every pixel's fractional level: the footprint is the longer pixel step, which
#: over-blurs (the box levels already average a full level spacing). -0.5 measured best on
#: a textured plane against an 8x supersampled truth (RMSE 4.6 -> 3.3 at 4x minification;
#: no change where the level is far from 0); see tests/test_mipmap.py.
LOD_BIAS = -0.5
LevelKey = tuple[int, int]


def _next_count(n: int, centres: str) -> int:
    """Sample count of the next coarser level along one axis (== n: no coarser level)."""
    if centres == "corner":
        return n if n <= 2 else -(-(n - 1) // 2) + 1
    return n if n <= 1 else -(-n // 2)


def _axis_chain(n: int, centres: str) -> list[int]:
    chain = [n]
    while (m := _next_count(chain[-1], centres)) != chain[-1]:
        chain.append(m)
    return chain


def box_weights(
    n_fine: int, n_coarse: int, centres: str, flip: bool = False
) -> tuple[NDArray[np.int64], NDArray[np.float32]]:
    """Sparse box-filter rows: ``(idx, w)`` of shape ``(n_coarse, K)``; coarse sample ``j`` is
    ``sum_k w[j, k] * fine[idx[j, k]]`` (module docstring). ``flip`` is the axis' texture
    orientation (st rows run down t); the weights do not depend on it but the centres do."""
    sf, of = axis_affine(n_fine, centres, flip)  # type: ignore[arg-type]
    sc, oc = axis_affine(n_coarse, centres, flip)  # type: ignore[arg-type]
    pf = (np.arange(n_fine) - of) / sf
    pc = (np.arange(n_coarse) - oc) / sc
    hf, hc = 1.0 / abs(sf), 1.0 / abs(sc)
    lo = np.maximum(pf[None, :] - hf / 2, pc[:, None] - hc / 2)
    hi = np.minimum(pf[None, :] + hf / 2, pc[:, None] + hc / 2)
    dense = np.clip(hi - lo, 0.0, None)
    dense /= dense.sum(axis=1, keepdims=True)
    k = int((dense > 0).sum(axis=1).max())
    idx = np.argsort(~(dense > 0), axis=1, kind="stable")[:, :k]  # the non-zero ones first
    w = np.take_along_axis(dense, idx, axis=1)
    return idx.astype(np.int64), w.astype(np.float32)


def _reduce_axis(
    a: NDArray[np.float32], axis: int, idx: NDArray[np.int64], w: NDArray[np.float32]
) -> NDArray[np.float32]:
    shape = [1] * a.ndim
    shape[axis] = idx.shape[0]
    out = np.zeros((*a.shape[:axis], idx.shape[0], *a.shape[axis + 1 :]), np.float32)
    for k in range(idx.shape[1]):
        out += np.take(a, idx[:, k], axis=axis) * w[:, k].reshape(shape)
    return out


def _coarse_slab(slab: LightSlab, uv: tuple[int, int], st: tuple[int, int]) -> LightSlab:
    return LightSlab(slab.uv, slab.st, uv, st, slab.uv_centres, slab.st_centres, slab.name)


def _downsample(samples: NDArray[np.uint8], fine: LightSlab, coarse: LightSlab) -> NDArray[np.uint8]:
    """Box-filter ``samples`` (NV, NU, NT, NS, 3) of ``fine`` onto ``coarse``'s grid."""
    (nu, nv), (ns, nt) = fine.uv_samples, fine.st_samples
    (mu, mv), (ms, mt) = coarse.uv_samples, coarse.st_samples
    out = np.empty((*coarse.shape, 3), np.uint8)
    st_w = (box_weights(nt, mt, fine.st_centres, True), box_weights(ns, ms, fine.st_centres))
    uv_w = (box_weights(nv, mv, fine.uv_centres), box_weights(nu, mu, fine.uv_centres))
    if (mv, mu) == (nv, nu):  # st only: one uv row at a time bounds the float memory
        for iv in range(nv):
            a = samples[iv].astype(np.float32)
            a = _reduce_axis(_reduce_axis(a, 1, *st_w[0]), 2, *st_w[1])
            out[iv] = np.clip(np.rint(a), 0, 255).astype(np.uint8)
        return out
    a = samples.astype(np.float32)
    if (mt, ms) != (nt, ns):
        a = _reduce_axis(_reduce_axis(a, 2, *st_w[0]), 3, *st_w[1])
    a = _reduce_axis(_reduce_axis(a, 0, *uv_w[0]), 1, *uv_w[1])
    out[...] = np.clip(np.rint(a), 0, 255).astype(np.uint8)
    return out


@dataclass
class MipMap:
    """The levels of a light field's 4D mipmap (module docstring); level ``(0, 0)`` is the
    light field itself. ``level_slabs[(a, b)]`` gives each level's slabs (a slab whose grid
    cannot shrink further along an axis repeats its coarsest level). Levels are light
    fields, materialised on first use when ``loader`` (a stored mipmap) supplies them."""

    base: LightField
    level_slabs: dict[LevelKey, list[LightSlab]]
    n_uv_levels: int
    n_st_levels: int
    loader: Callable[[int, int], list[NDArray[np.uint8]]] | None = None
    _levels: dict[LevelKey, LightField] = field(default_factory=dict, repr=False)

    @property
    def level_keys(self) -> list[LevelKey]:
        return sorted(self.level_slabs)

    def level(self, a: int, b: int) -> LightField:
        """Level ``(a, b)`` (uv reduced ``a`` times, st ``b`` times) as a light field."""
        if (a, b) == (0, 0):
            return self.base
        key = (min(a, self.n_uv_levels - 1), min(b, self.n_st_levels - 1))
        lf = self._levels.get(key)
        if lf is None:
            if self.loader is None:
                raise KeyError(f"mipmap level {key} was not built")
            lf = LightField(self.level_slabs[key], self.loader(*key), background_rgb=self.base.background_rgb)
            self._levels[key] = lf
        return lf

    @property
    def extra_bytes(self) -> int:
        """Bytes of all levels but level 0 (RGB uint8)."""
        return int(
            sum(
                3 * math.prod(s.shape)
                for key, slabs in self.level_slabs.items()
                if key != (0, 0)
                for s in slabs
            )
        )

    def level_scales(self, k: int) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Slab ``k``'s sample spacing at each uv level and each st level, in level-0
        samples (1 at level 0, about 2**level above)."""
        base = self.level_slabs[(0, 0)][k]
        (su0, _), _ = base.uv_index_affine()
        (ss0, _), _ = base.st_index_affine()
        uv = [
            abs(su0) / max(abs(self.level_slabs[(a, 0)][k].uv_index_affine()[0][0]), 1e-300)
            for a in range(self.n_uv_levels)
        ]
        st = [
            abs(ss0) / max(abs(self.level_slabs[(0, b)][k].st_index_affine()[0][0]), 1e-300)
            for b in range(self.n_st_levels)
        ]
        return np.asarray(uv), np.asarray(st)


def build_mipmap(
    lf: LightField | SampleSource,
    max_uv_levels: int | None = None,
    max_st_levels: int | None = None,
    progress: bool = False,
) -> MipMap:
    """Every level of ``lf``'s 4D mipmap, in memory (a :class:`SampleSource` such as a
    ``.lfz`` is decoded first). ``max_*_levels`` caps the level counts (level 0 included)."""
    if not isinstance(lf, LightField):
        to_lf = getattr(lf, "to_lightfield", None)
        if to_lf is None:
            raise TypeError(f"build_mipmap needs a LightField or a decodable source, got {type(lf)}")
        lf = to_lf()
    assert isinstance(lf, LightField)
    chains = []
    for slab in lf.slabs:
        (nu, nv), (ns, nt) = slab.uv_samples, slab.st_samples
        cu, cv = _axis_chain(nu, slab.uv_centres), _axis_chain(nv, slab.uv_centres)
        cs, ct = _axis_chain(ns, slab.st_centres), _axis_chain(nt, slab.st_centres)
        chains.append((cu, cv, cs, ct))
    n_uv = max(max(len(c[0]), len(c[1])) for c in chains)
    n_st = max(max(len(c[2]), len(c[3])) for c in chains)
    n_uv = min(n_uv, max_uv_levels or n_uv)
    n_st = min(n_st, max_st_levels or n_st)

    def pick(chain: list[int], i: int) -> int:
        return chain[min(i, len(chain) - 1)]

    level_slabs: dict[LevelKey, list[LightSlab]] = {}
    for a in range(n_uv):
        for b in range(n_st):
            level_slabs[(a, b)] = [
                _coarse_slab(s, (pick(cu, a), pick(cv, a)), (pick(cs, b), pick(ct, b)))
                for s, (cu, cv, cs, ct) in zip(lf.slabs, chains, strict=True)
            ]
    mm = MipMap(lf, level_slabs, n_uv, n_st)
    samples0 = [lf.sample_array(k)[..., :3] for k in range(len(lf.slabs))]
    from tqdm import tqdm

    with tqdm(total=n_uv * n_st - 1, desc="mipmap", unit="level", disable=not progress) as bar:
        for b in range(n_st):
            for a in range(n_uv):
                if (a, b) == (0, 0):
                    continue
                # each level from its nearest finer neighbour: st first along a = 0, then uv
                src = (a - 1, b) if a > 0 else (0, b - 1)
                prev = samples0 if src == (0, 0) else mm._levels[src].samples
                out = [
                    _downsample(np.asarray(prev[k]), level_slabs[src][k], level_slabs[(a, b)][k])
                    for k in range(len(lf.slabs))
                ]
                mm._levels[(a, b)] = LightField(level_slabs[(a, b)], out, background_rgb=lf.background_rgb)
                bar.update()
    return mm


# -- storing ----------------------------------------------------------------------------------
def save_mipmap(mipmap: MipMap, path: str | Path | LightFieldStore) -> None:
    """Write ``mipmap``'s levels into the store at ``path`` (which must hold its base light
    field's slabs); replaces a previous mipmap there."""
    store = path if isinstance(path, LightFieldStore) else LightFieldStore.open(path)
    if [s.to_dict() for s in store.slabs] != [s.to_dict() for s in mipmap.base.slabs]:
        raise ValueError(f"{store.path}: the mipmap was built for other slabs than the store's")
    levels = [
        (a, b, mipmap.level_slabs[(a, b)], mipmap.level(a, b).samples)
        for a, b in mipmap.level_keys
        if (a, b) != (0, 0)
    ]
    store.write_mipmap(
        levels,
        {"filter": MIPMAP_FILTER, "n_uv_levels": mipmap.n_uv_levels, "n_st_levels": mipmap.n_st_levels},
    )


def open_mipmap(path: str | Path, base: LightField | None = None) -> MipMap | None:
    """The mipmap stored with the store at ``path``, or None (none, or stale: the images
    changed since). Levels are read, and checksum-verified, when first rendered. ``base``:
    the store's light field when already open (else it is loaded)."""
    store = LightFieldStore.open(path, mode="r")
    levels = store.mipmap_levels()
    if levels is None:
        return None
    attrs = store.mipmap_attrs
    if base is None:
        base = store.to_lightfield()
    level_slabs: dict[LevelKey, list[LightSlab]] = {(0, 0): list(store.slabs)}
    for a, b, slabs in levels:
        level_slabs[(a, b)] = slabs
    n_uv = int(attrs.get("n_uv_levels", 1 + max(a for a, _ in level_slabs)))
    n_st = int(attrs.get("n_st_levels", 1 + max(b for _, b in level_slabs)))
    return MipMap(base, level_slabs, n_uv, n_st, loader=lambda a, b: store.read_mipmap_level(a, b))


def mipmap_for(lf: LightField | SampleSource, mipmap: bool | MipMap) -> MipMap:
    """Resolve ``render_camera``'s ``mipmap`` argument: a :class:`MipMap` as it is; True: the
    one cached on ``lf``, else the one stored with the store ``lf`` was opened from (when
    current), else built now (and cached on ``lf``)."""
    if isinstance(mipmap, MipMap):
        return mipmap
    cached = getattr(lf, "__dict__", {}).get("_mipmap")
    if isinstance(cached, MipMap):
        return cached
    mm = None
    store_path = getattr(lf, "__dict__", {}).get("_store_path")
    if isinstance(lf, LightField) and store_path is not None:
        mm = open_mipmap(store_path, base=lf)
    if mm is None:
        mm = build_mipmap(lf)
    object.__setattr__(lf, "_mipmap", mm)  # sources are frozen dataclasses
    return mm


# -- level selection ----------------------------------------------------------------------------
def _footprint(
    A: NDArray[np.float64],
    scale: tuple[float, float, float, float],
    xs: NDArray[np.float64],
    ys: NDArray[np.float64],
) -> NDArray[np.float64]:
    """Longer of the x and y pixel steps of the index map ``p -> idx`` (level-0 samples)."""
    su, ou, sv, ov = scale
    r0 = su * A[0] + ou * A[2]
    r1 = sv * A[1] + ov * A[2]
    r2 = A[2]
    h = r2[0] * xs + r2[1] * ys + r2[2]
    n0 = r0[0] * xs + r0[1] * ys + r0[2]
    n1 = r1[0] * xs + r1[1] * ys + r1[2]
    with np.errstate(divide="ignore", invalid="ignore"):
        inv2 = 1.0 / (h * h)
        du_dx = (r0[0] * h - n0 * r2[0]) * inv2
        dv_dx = (r1[0] * h - n1 * r2[0]) * inv2
        du_dy = (r0[1] * h - n0 * r2[1]) * inv2
        dv_dy = (r1[1] * h - n1 * r2[1]) * inv2
        fp = np.maximum(np.hypot(du_dx, dv_dx), np.hypot(du_dy, dv_dy))
    return np.where(np.isfinite(fp), fp, 0.0)


def _fractional_level(fp: NDArray[np.float64], scales: NDArray[np.float64]) -> NDArray[np.float64]:
    if scales.size == 1:
        return np.zeros_like(fp)
    # the bias scales the footprint by 2**LOD_BIAS; np.interp clamps to levels 0..n-1
    return np.interp(
        np.log2(np.maximum(fp, 1e-12)) + LOD_BIAS,
        np.log2(scales),
        np.arange(scales.size, dtype=np.float64),
    )


def pixel_levels(
    mipmap: MipMap, camera: PinholeCamera, coverage: NDArray[np.int32]
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Fractional ``(uv_level, st_level)`` of every pixel (0 where no slab covers it)."""
    H, W = coverage.shape
    ys, xs = np.mgrid[0:H, 0:W].astype(np.float64)
    l_uv = np.zeros((H, W))
    l_st = np.zeros((H, W))
    for k, slab in enumerate(mipmap.base.slabs):
        mask = coverage == k
        if not mask.any():
            continue
        m = slab_pixel_map(camera, slab)
        (su, ou), (sv, ov) = slab.uv_index_affine()
        (ss, os_), (st, ot) = slab.st_index_affine()
        uv_scales, st_scales = mipmap.level_scales(k)
        x, y = xs[mask], ys[mask]
        l_uv[mask] = _fractional_level(_footprint(m.A_uv, (su, ou, sv, ov), x, y), uv_scales)
        l_st[mask] = _fractional_level(_footprint(m.A_st, (ss, os_, st, ot), x, y), st_scales)
    return l_uv, l_st


def level_disparity(mipmap: MipMap, a: int, b: int, disparity: float) -> float:
    """The focal-plane disparity (st px per uv step) of level ``(a, b)`` for ``disparity`` at
    level 0 (slab 0's spacings): st pixels shrink, uv steps grow."""
    if disparity == 0.0:
        return 0.0
    uv_scales, st_scales = mipmap.level_scales(0)
    a = min(a, uv_scales.size - 1)
    b = min(b, st_scales.size - 1)
    return float(disparity * uv_scales[a] / st_scales[b])


def _axis_weights(level: NDArray[np.float64], eps: float) -> dict[int, NDArray[np.float32]]:
    """Linear weights per pixel of each integer level along one axis (> ``eps`` somewhere)."""
    lo = np.floor(level)
    frac = (level - lo).astype(np.float32)
    frac[frac < eps] = 0.0
    frac[frac > 1 - eps] = 1.0
    lo_i = lo.astype(np.int64)
    out: dict[int, NDArray[np.float32]] = {}
    for n in range(int(lo_i.min(initial=0)), int(lo_i.max(initial=0)) + 2):
        w = np.where(lo_i == n, 1.0 - frac, 0.0) + np.where(lo_i == n - 1, frac, 0.0)
        if w.max(initial=0.0) > 0:
            out[n] = w.astype(np.float32)
    return out


def level_weights(
    l_uv: NDArray[np.float64], l_st: NDArray[np.float64], eps: float = 1e-3
) -> dict[LevelKey, NDArray[np.float32]]:
    """Bilinear blend weights per pixel of the levels any pixel needs: separable, the
    product of the linear weights along the uv and the st level (fractions within ``eps``
    of a level snap to it)."""
    w_uv = _axis_weights(l_uv, eps)
    w_st = _axis_weights(l_st, eps)
    out: dict[LevelKey, NDArray[np.float32]] = {}
    for a, wa in w_uv.items():
        for b, wb in w_st.items():
            w = wa * wb
            if w.max(initial=0.0) > 0:
                out[(a, b)] = w
    return out


def render_mipmapped(
    lf: LightField | SampleSource,
    camera: PinholeCamera,
    mode: str,
    mipmap: bool | MipMap,
    disparity: float,
    aperture: int,
    background_rgb: tuple[int, int, int] | None,
) -> Any:
    """``render_camera_full`` through the 4D mipmap (module docstring): a RenderResult."""

    if mode == "depth":
        raise RenderError(
            "mipmap rendering does not support mode depth (the depth channel "
            "has no prefiltered levels); use nearest, uv or uvst"
        )
    mm = mipmap_for(lf, mipmap)
    if [s.to_dict() for s in mm.base.slabs] != [s.to_dict() for s in lf.slabs]:
        raise RenderError("the mipmap was built for another light field (its slabs differ)")
    base = render_camera_full(lf, camera, mode, disparity, aperture, background_rgb)
    l_uv, l_st = pixel_levels(mm, camera, base.coverage)
    weights = level_weights(l_uv, l_st)
    if set(weights) <= {(0, 0)}:
        return base
    acc = np.zeros(base.image.shape, np.float32)
    for (a, b), w in weights.items():
        if (a, b) == (0, 0):
            img = base.image
        else:
            img = render_camera_full(
                mm.level(a, b),
                camera,
                mode,
                level_disparity(mm, a, b, disparity),
                aperture,
                background_rgb or mm.base.background_rgb,
            ).image
        acc += img.astype(np.float32) * w[..., None]
    image = np.clip(np.rint(acc), 0, 255).astype(np.uint8)
    return RenderResult(image, base.coverage)
