"""Planar quadrilaterals in homogeneous 3-space, with projective texture maps.

Conventions
-----------
* A point is a homogeneous 4-vector ``x y z w``. ``w = 0`` is a point at infinity (a
  direction). Finite corners with ``w < 0`` are negated on input, so every finite point is
  stored with ``w > 0``; a quadrilateral is either all finite or all at infinity.
* Each corner carries texture coordinates ``(a, b)``; for the uv plane these are ``(u, v)``
  and for the st plane ``(s, t)``. The map from texture coordinates to the plane is the
  projective map ``X = M @ [a, b, 1]`` (``M`` is 4x3) that sends every corner's texture
  coordinates to that corner. Its inverse is ``tex_h = M_inv @ X``, then ``(a, b) =
  tex_h[:2] / tex_h[2]``.
* ``M`` is signed so that points inside the quadrilateral have ``tex_h[2] > 0`` for their
  canonical representative (``w > 0`` for a finite plane, the corner directions' side for a
  plane at infinity). Oriented-projective tests in the renderer rely on this.
* Units are whatever the source uses (lightpack: arbitrary; our scans: mm).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ._errors import LightslabError
from ._types import F64

#: Relative tolerance on the smallest singular value of the corner matrix for planarity.
PLANARITY_RTOL = 1e-7


class GeometryError(LightslabError, ValueError):
    """Bad slab geometry; the message says which quadrilateral and what is wrong."""


def _dlt_homography(src_h: F64, dst_h: F64) -> F64:
    """3x3 ``H`` with ``dst_h[i] ~ H @ src_h[i]`` from 4+ homogeneous correspondences.

    Both sides are Hartley-normalised (finite points only are used for the similarity), so
    the null-space solve stays well conditioned at any coordinate scale.
    """

    def normaliser(pts: F64) -> F64:
        finite = np.abs(pts[:, 2]) > 1e-12 * np.max(np.abs(pts))
        if finite.sum() >= 2:
            xy = pts[finite, :2] / pts[finite, 2:3]
            centre = xy.mean(axis=0)
            spread = np.sqrt(((xy - centre) ** 2).sum(axis=1)).mean()
            scale = np.sqrt(2.0) / spread if spread > 0 else 1.0
        else:
            centre = np.zeros(2)
            scale = 1.0 / max(np.abs(pts[:, :2]).max(), 1e-300)
        return np.array([[scale, 0.0, -scale * centre[0]], [0.0, scale, -scale * centre[1]], [0, 0, 1.0]])

    T_src = normaliser(src_h)
    T_dst = normaliser(dst_h)
    s = src_h @ T_src.T
    d = dst_h @ T_dst.T
    s /= np.linalg.norm(s, axis=1, keepdims=True)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    rows = []
    for (x, y, w), (X, Y, W) in zip(s, d, strict=True):
        rows.append([0, 0, 0, -W * x, -W * y, -W * w, Y * x, Y * y, Y * w])
        rows.append([W * x, W * y, W * w, 0, 0, 0, -X * x, -X * y, -X * w])
        rows.append([-Y * x, -Y * y, -Y * w, X * x, X * y, X * w, 0, 0, 0])
    _, sv, vt = np.linalg.svd(np.asarray(rows, dtype=np.float64))
    if sv[-2] < 1e-10 * sv[0]:
        raise GeometryError("degenerate correspondences: the homography is not unique")
    H_norm = vt[-1].reshape(3, 3)
    return np.linalg.inv(T_dst) @ H_norm @ T_src


@dataclass(frozen=True)
class Quad:
    """A convex planar quadrilateral with per-corner texture coordinates.

    ``corners_xyzw`` is (4, 4), ``tex`` is (4, 2), corners in file order (lightpack order:
    0, 1, 2, 3 around the boundary).
    """

    corners_xyzw: F64
    tex: F64
    name: str = "quad"
    M: F64 = field(init=False, repr=False, compare=False)
    M_inv: F64 = field(init=False, repr=False, compare=False)
    plane: F64 = field(init=False, repr=False, compare=False)
    tex_edges: F64 = field(init=False, repr=False, compare=False)

    def __init__(self, corners_xyzw: ArrayLike, tex: ArrayLike, name: str = "quad") -> None:
        X = np.array(corners_xyzw, dtype=np.float64)
        T = np.array(tex, dtype=np.float64)
        if X.shape != (4, 4):
            raise GeometryError(f"{name}: corners must be 4 x (x y z w), got shape {X.shape}")
        if T.shape != (4, 2):
            raise GeometryError(f"{name}: texture coordinates must be 4 x (a b), got {T.shape}")
        if not (np.isfinite(X).all() and np.isfinite(T).all()):
            raise GeometryError(f"{name}: corners and texture coordinates must be finite")
        scale = np.abs(X).max(axis=1)
        if (scale == 0).any():
            raise GeometryError(f"{name}: a corner is the zero vector (0 0 0 0)")
        at_inf = np.abs(X[:, 3]) <= 1e-12 * scale
        if at_inf.any() and not at_inf.all():
            raise GeometryError(
                f"{name}: corners mix finite points and points at infinity (w = 0); "
                "a quadrilateral is either all finite or all at infinity"
            )
        X[at_inf, 3] = 0.0
        X[X[:, 3] < 0] *= -1.0
        # Condition finite corners (centroid to the origin, unit extent) before the SVD:
        # far from the origin or at 1e6 scales the plane's normal would otherwise be a
        # small part of a unit vector and lose digits with the scale.
        C = np.eye(4)
        if not at_inf.any():
            p = X[:, :3] / X[:, 3:4]
            centre = p.mean(axis=0)
            extent = float(np.abs(p - centre).max()) or 1.0
            C[:3, :3] /= extent
            C[:3, 3] = -centre / extent
        Xc = X @ C.T
        Xn = Xc / np.linalg.norm(Xc, axis=1, keepdims=True)
        _, sv, vt = np.linalg.svd(Xn)
        if sv[2] < 1e-9 * sv[0]:
            raise GeometryError(f"{name}: corners are collinear or coincide (degenerate)")
        if sv[3] > PLANARITY_RTOL * sv[0]:
            raise GeometryError(
                f"{name}: corners are not coplanar (relative deviation {sv[3] / sv[0]:.3g}, "
                f"tolerance {PLANARITY_RTOL:g})"
            )
        plane = C.T @ vt[3]
        plane /= np.linalg.norm(plane)
        basis = vt[:3].T  # 4x3, orthonormal columns spanning the (conditioned) plane
        coords = Xc @ basis  # corners in the plane's own projective coordinates
        tex_h = np.hstack([T, np.ones((4, 1))])
        area2 = _polygon_area2(T)
        if abs(area2) < 1e-12:
            raise GeometryError(f"{name}: texture coordinates are degenerate (zero area)")
        if not _is_convex(T):
            raise GeometryError(f"{name}: texture coordinates do not form a convex quadrilateral")
        G = _dlt_homography(tex_h, coords)
        M = basis @ G  # conditioned frame until the checks are done
        # Per-corner scale k_i with M tex_i = k_i X_i: all must share one sign.
        mapped = tex_h @ M.T
        k = np.einsum("ij,ij->i", mapped, Xc) / np.einsum("ij,ij->i", Xc, Xc)
        if not ((k > 0).all() or (k < 0).all()):
            raise GeometryError(
                f"{name}: corners are not convex in the order given (self-intersecting, or "
                "their texture coordinates are ordered differently)"
            )
        if k[0] < 0:
            M = -M
        resid = mapped / np.linalg.norm(mapped, axis=1, keepdims=True)
        if np.abs(np.abs(np.einsum("ij,ij->i", resid, Xn)) - 1).max() > 1e-6:
            raise GeometryError(f"{name}: texture map does not reproduce the corners")
        # Left inverse from the conditioned map (well scaled), then both to world points.
        M_inv = np.linalg.pinv(M) @ C
        M = np.linalg.inv(C) @ M
        scale_M = np.abs(M).max()
        M, M_inv = M / scale_M, M_inv * scale_M
        # Orient the plane so that positive side is where normal points; inward edges in tex.
        edges = np.empty((4, 3))
        sign = 1.0 if area2 > 0 else -1.0
        for i in range(4):
            a0, b0 = T[i]
            a1, b1 = T[(i + 1) % 4]
            # line through the edge; positive inside
            nrm = np.array([-(b1 - b0), a1 - a0]) * sign
            nrm /= np.linalg.norm(nrm)
            edges[i] = [nrm[0], nrm[1], -(nrm[0] * a0 + nrm[1] * b0)]
        object.__setattr__(self, "corners_xyzw", X)
        object.__setattr__(self, "tex", T)
        object.__setattr__(self, "name", name)
        object.__setattr__(self, "M", M)
        object.__setattr__(self, "M_inv", M_inv)
        object.__setattr__(self, "plane", plane)
        object.__setattr__(self, "tex_edges", edges)

    @property
    def at_infinity(self) -> bool:
        """True when every corner has ``w = 0`` (the plane at infinity)."""
        return bool((self.corners_xyzw[:, 3] == 0).all())

    def tex_to_xyzw(self, tex: ArrayLike) -> F64:
        """Texture coordinates (..., 2) to canonical homogeneous points (..., 4)."""
        t = np.asarray(tex, dtype=np.float64)
        th = np.concatenate([t, np.ones((*t.shape[:-1], 1))], axis=-1)
        return th @ self.M.T

    def xyzw_to_tex_h(self, X: ArrayLike) -> F64:
        """Homogeneous points on the plane (..., 4) to homogeneous tex (..., 3)."""
        return np.asarray(X, dtype=np.float64) @ self.M_inv.T

    def contains_tex(self, tex: ArrayLike, eps: float = 1e-9) -> NDArray[np.bool_]:
        """Whether texture coordinates (..., 2) lie inside the texture quadrilateral."""
        t = np.asarray(tex, dtype=np.float64)
        d = t[..., 0, None] * self.tex_edges[:, 0] + t[..., 1, None] * self.tex_edges[:, 1]
        d = d + self.tex_edges[:, 2]
        return np.all(d >= -eps, axis=-1)

    def centroid_xyzw(self) -> F64:
        """Canonical point at the texture centroid."""
        return self.tex_to_xyzw(self.tex.mean(axis=0))

    def axis_directions(self) -> tuple[F64, F64]:
        """World directions of increasing a and b at the texture centroid (unit 3-vectors).

        For a plane at infinity these are the directions in which the represented direction
        turns.
        """
        c = self.tex.mean(axis=0)
        h = 1e-6 * max(np.ptp(self.tex[:, 0]), np.ptp(self.tex[:, 1]))
        out = []
        for da in (np.array([h, 0.0]), np.array([0.0, h])):
            p1 = self.tex_to_xyzw(c + da)
            p0 = self.tex_to_xyzw(c - da)
            if self.at_infinity:
                v = p1[:3] / np.linalg.norm(p1[:3]) - p0[:3] / np.linalg.norm(p0[:3])
            else:
                v = p1[:3] / p1[3] - p0[:3] / p0[3]
            out.append(v / np.linalg.norm(v))
        return out[0], out[1]

    def to_dict(self) -> dict[str, list[list[float]]]:
        return {"xyzw": self.corners_xyzw.tolist(), "tex": self.tex.tolist()}


def _polygon_area2(T: F64) -> float:
    x, y = T[:, 0], T[:, 1]
    return float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))


def _is_convex(T: F64) -> bool:
    crosses = []
    for i in range(4):
        p0, p1, p2 = T[i], T[(i + 1) % 4], T[(i + 2) % 4]
        e0, e1 = p1 - p0, p2 - p1
        crosses.append(e0[0] * e1[1] - e0[1] * e1[0])
    c = np.array(crosses)
    return bool((c > 0).all() or (c < 0).all())
