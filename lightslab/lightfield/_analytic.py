"""Procedural scenes whose radiance is known exactly for every ray.

Used as ground truth: sample a slab exactly (one ray per sample, no prefilter), render
novel views from it, and compare with exact ray evaluation of the same scene.

A scene is a set of opaque textured primitives:

* a **plane patch** (centre ``c``, in-plane unit axes ``e1``, ``e2``, half sizes): texture
  coordinates ``(a, b)`` are the hit point's offsets along ``e1``, ``e2`` (scene units);
* a **sphere** (centre, radius): texture coordinates are the hit point's x, y, z.

Colours are smooth sums of sinusoids (``0.5 + 0.5 sin(2 pi f . p + phase)`` per channel,
several frequencies), scaled to 0..255, so error against sampling density is well
defined; ``checker`` adds a hard-edged checkerboard. Rays that miss get the background.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numba as nb
import numpy as np
from numpy.typing import NDArray

from ._camera import PinholeCamera
from ._slab import LightSlab
from ._types import F64

KIND_PLANE, KIND_SPHERE = 0, 1
# Primitive row: kind, centre(3), e1(3), e2(3), half1, half2 | radius, checker period,
# then texture: 3 channels x 2 waves x (fa, fb, fc, phase).
_TEX0 = 14
ROW = _TEX0 + 24


@dataclass
class AnalyticScene:
    """Opaque textured primitives plus a background colour (RGB 0..255)."""

    rows: list[F64] = field(default_factory=list)
    background_rgb: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def add_plane(
        self,
        centre: list[float] | F64,
        e1: list[float] | F64,
        e2: list[float] | F64,
        half_sizes: tuple[float, float] = (1e9, 1e9),
        freq: float = 1.0,
        seed: int = 0,
        checker: float = 0.0,
    ) -> AnalyticScene:
        """A rectangle; ``freq`` is the texture's base frequency in cycles per unit."""
        r = np.zeros(ROW)
        r[0] = KIND_PLANE
        a1 = np.asarray(e1, float)
        a2 = np.asarray(e2, float)
        r[1:4], r[4:7], r[7:10] = centre, a1 / np.linalg.norm(a1), a2 / np.linalg.norm(a2)
        r[10], r[11] = half_sizes
        r[13] = checker
        r[_TEX0:] = _texture(freq, seed)
        self.rows.append(r)
        return self

    def add_sphere(
        self, centre: list[float] | F64, radius: float, freq: float = 1.0, seed: int = 1
    ) -> AnalyticScene:
        r = np.zeros(ROW)
        r[0] = KIND_SPHERE
        r[1:4] = centre
        r[12] = radius
        r[_TEX0:] = _texture(freq, seed)
        self.rows.append(r)
        return self

    @property
    def table(self) -> F64:
        return np.array(self.rows, dtype=np.float64).reshape(-1, ROW)

    def radiance(self, origin: F64, direction: F64) -> F64:
        """RGB (..., 3) in 0..255 along rays ``origin + lambda * direction``, lambda > 0."""
        o = np.ascontiguousarray(np.broadcast_to(origin, direction.shape).reshape(-1, 3))
        d = np.ascontiguousarray(direction.reshape(-1, 3), dtype=np.float64)
        out = np.empty((o.shape[0], 3))
        _trace(self.table, np.asarray(self.background_rgb, float), o, d, out)
        return out.reshape(direction.shape)

    def render(self, camera: PinholeCamera) -> NDArray[np.uint8]:
        """Exact view of a pinhole camera, rays through pixel centres."""
        d = camera.pixel_directions()
        rgb = self.radiance(np.broadcast_to(camera.centre, d.shape), d)
        return _to_u8(rgb)

    def sample_slab(self, slab: LightSlab) -> NDArray[np.uint8]:
        """Exact samples (NV, NU, NT, NS, 3): one ray per (uv sample, st sample) pair."""
        nv, nu, nt, ns = slab.shape
        cols, rows = np.meshgrid(np.arange(ns, dtype=float), np.arange(nt, dtype=float))
        X_st = slab.st.tex_to_xyzw(slab.index_to_st(np.stack([cols, rows], axis=-1)))
        ius, ivs = np.meshgrid(np.arange(nu, dtype=float), np.arange(nv, dtype=float))
        X_uv = slab.uv.tex_to_xyzw(slab.index_to_uv(np.stack([ius, ivs], axis=-1)))
        out = np.empty((nv * nu, nt * ns, 3), dtype=np.uint8)
        _trace_slab(
            self.table,
            np.asarray(self.background_rgb, float),
            np.ascontiguousarray(X_uv.reshape(-1, 4)),
            np.ascontiguousarray(X_st.reshape(-1, 4)),
            out,
        )
        return out.reshape(nv, nu, nt, ns, 3)


def _to_u8(rgb: F64) -> NDArray[np.uint8]:
    return np.clip(np.rint(rgb), 0, 255).astype(np.uint8)


def _texture(freq: float, seed: int) -> F64:
    rng = np.random.default_rng(seed)
    tex = np.empty((3, 2, 4))
    for c in range(3):
        for w in range(2):
            f = freq * (1.0 + 1.5 * w)
            direction = rng.normal(size=3)
            direction /= np.linalg.norm(direction)
            tex[c, w, :3] = f * direction
            tex[c, w, 3] = rng.uniform(0, 2 * np.pi)
    return tex.reshape(-1)


@nb.njit(cache=True)
def _shade(row: np.ndarray, p: np.ndarray) -> tuple[float, float, float]:
    if row[0] == KIND_PLANE:
        rel0 = p[0] - row[1]
        rel1 = p[1] - row[2]
        rel2 = p[2] - row[3]
        a = rel0 * row[4] + rel1 * row[5] + rel2 * row[6]
        b = rel0 * row[7] + rel1 * row[8] + rel2 * row[9]
        q0, q1, q2 = a, b, 0.0
    else:
        q0, q1, q2 = p[0] - row[1], p[1] - row[2], p[2] - row[3]
    rgb = np.zeros(3)
    for c in range(3):
        val = 0.0
        for w in range(2):
            base = _TEX0 + (c * 2 + w) * 4
            arg = row[base] * q0 + row[base + 1] * q1 + row[base + 2] * q2
            val += 0.5 + 0.5 * np.sin(2 * np.pi * arg + row[base + 3])
        rgb[c] = 127.5 * val
    if row[13] > 0.0:
        cell = int(np.floor(q0 / row[13])) + int(np.floor(q1 / row[13])) + int(np.floor(q2 / row[13]))
        scale = 1.0 if cell % 2 == 0 else 0.35
        for c in range(3):
            rgb[c] *= scale
    return rgb[0], rgb[1], rgb[2]


@nb.njit(cache=True)
def _trace_one(
    table: np.ndarray,
    bg: np.ndarray,
    ox: float,
    oy: float,
    oz: float,
    dx: float,
    dy: float,
    dz: float,
) -> tuple[float, float, float]:
    best = np.inf
    hit = -1
    for j in range(table.shape[0]):
        row = table[j]
        if row[0] == KIND_PLANE:
            nx = row[5] * row[9] - row[6] * row[8]
            ny = row[6] * row[7] - row[4] * row[9]
            nz = row[4] * row[8] - row[5] * row[7]
            den = nx * dx + ny * dy + nz * dz
            if den == 0.0:
                continue
            lam = (nx * (row[1] - ox) + ny * (row[2] - oy) + nz * (row[3] - oz)) / den
            if lam <= 0.0 or lam >= best:
                continue
            px = ox + lam * dx - row[1]
            py = oy + lam * dy - row[2]
            pz = oz + lam * dz - row[3]
            a = px * row[4] + py * row[5] + pz * row[6]
            b = px * row[7] + py * row[8] + pz * row[9]
            if abs(a) <= row[10] and abs(b) <= row[11]:
                best = lam
                hit = j
        else:
            rx = ox - row[1]
            ry = oy - row[2]
            rz = oz - row[3]
            aa = dx * dx + dy * dy + dz * dz
            bb = rx * dx + ry * dy + rz * dz
            cc = rx * rx + ry * ry + rz * rz - row[12] ** 2
            disc = bb * bb - aa * cc
            if disc < 0.0:
                continue
            sq = np.sqrt(disc)
            lam = (-bb - sq) / aa
            if lam <= 0.0:
                lam = (-bb + sq) / aa
            if lam <= 0.0 or lam >= best:
                continue
            best = lam
            hit = j
    if hit < 0:
        return bg[0], bg[1], bg[2]
    p = np.empty(3)
    p[0] = ox + best * dx
    p[1] = oy + best * dy
    p[2] = oz + best * dz
    return _shade(table[hit], p)


@nb.njit(parallel=True, cache=True)
def _trace(table: np.ndarray, bg: np.ndarray, o: np.ndarray, d: np.ndarray, out: np.ndarray) -> None:
    for i in nb.prange(o.shape[0]):
        r, g, b = _trace_one(table, bg, o[i, 0], o[i, 1], o[i, 2], d[i, 0], d[i, 1], d[i, 2])
        out[i, 0], out[i, 1], out[i, 2] = r, g, b


@nb.njit(parallel=True, cache=True)
def _trace_slab(
    table: np.ndarray, bg: np.ndarray, X_uv: np.ndarray, X_st: np.ndarray, out: np.ndarray
) -> None:
    """out[i, j] = radiance of the oriented line from X_uv[i] to X_st[j] (homogeneous)."""
    for i in nb.prange(X_uv.shape[0]):
        wu = X_uv[i, 3]
        for j in range(X_st.shape[0]):
            ws = X_st[j, 3]
            dx = wu * X_st[j, 0] - ws * X_uv[i, 0]
            dy = wu * X_st[j, 1] - ws * X_uv[i, 1]
            dz = wu * X_st[j, 2] - ws * X_uv[i, 2]
            if wu != 0.0:
                ox, oy, oz = X_uv[i, 0] / wu, X_uv[i, 1] / wu, X_uv[i, 2] / wu
            else:  # rays from infinity: start far back along the line
                n = np.sqrt(dx * dx + dy * dy + dz * dz)
                ox = X_st[j, 0] / ws - 1e6 * dx / n
                oy = X_st[j, 1] / ws - 1e6 * dy / n
                oz = X_st[j, 2] / ws - 1e6 * dz / n
            r, g, b = _trace_one(table, bg, ox, oy, oz, dx, dy, dz)
            out[i, j, 0] = min(max(np.rint(r), 0.0), 255.0)
            out[i, j, 1] = min(max(np.rint(g), 0.0), 255.0)
            out[i, j, 2] = min(max(np.rint(b), 0.0), 255.0)


def four_slab_box(
    half_uv: float = 10.0, half_st: float = 1.1, uv_n: int = 8, st_n: int = 64
) -> list[LightSlab]:
    """Four slabs around the origin, 90 degrees apart (paper figure 3c; lightpack's unit4
    arrangement): uv planes at distance ``half_uv``, st planes through the origin."""
    from ._quad import Quad

    tex = [[0, 0], [1, 0], [1, 1], [0, 1]]
    slabs = []
    H, h = half_uv, half_st
    # (uv corners, st corners) as in lightpack's unit4.lid: N, W, S, E.
    specs = [
        ([[-H, -H, H], [H, -H, H], [H, H, H], [-H, H, H]], [[-h, -h, 0], [h, -h, 0], [h, h, 0], [-h, h, 0]]),
        ([[H, -H, H], [H, -H, -H], [H, H, -H], [H, H, H]], [[0, -h, h], [0, -h, -h], [0, h, -h], [0, h, h]]),
        (
            [[H, -H, -H], [-H, -H, -H], [-H, H, -H], [H, H, -H]],
            [[h, -h, 0], [-h, -h, 0], [-h, h, 0], [h, h, 0]],
        ),
        (
            [[-H, -H, -H], [-H, -H, H], [-H, H, H], [-H, H, -H]],
            [[0, -h, -h], [0, -h, h], [0, h, h], [0, h, -h]],
        ),
    ]
    for name, (uvc, stc) in zip("NWSE", specs, strict=True):
        uvq = Quad(np.hstack([np.array(uvc, float), np.ones((4, 1))]), tex, f"{name} uv")
        stq = Quad(np.hstack([np.array(stc, float), np.ones((4, 1))]), tex, f"{name} st")
        slabs.append(LightSlab(uvq, stq, (uv_n, uv_n), (st_n, st_n), name=name))
    return slabs
