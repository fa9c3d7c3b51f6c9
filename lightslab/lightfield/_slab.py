"""The light slab of Levoy & Hanrahan (1996), section 2.

Conventions
-----------
* Samples of one slab are stored as ``samples[iv, iu, row, col, channel]``: the uv grid row
  by row (``iv`` along v, ``iu`` along u), then one st image per uv sample with rows
  top-first and columns left-first, exactly as image files are written.
* **uv sample centres** (``uv_centres="corner"``, lightpack's and the Stanford archive's
  convention): sample ``iu`` lies at ``u = iu / (NU - 1)``, so the first and last samples
  sit on the quadrilateral's edges. ``"cell"`` puts them at ``(iu + 0.5) / NU``.
* **st sample centres** (``st_centres="cell"``): column ``col`` lies at
  ``s = (col + 0.5) / NS``; row ``row`` lies at ``t = 1 - (row + 0.5) / NT``: t runs *up*
  the image (OpenGL/lightpack texture orientation), rows run down. ``"corner"`` puts them
  at ``col / (NS - 1)`` and ``1 - row / (NT - 1)``.
* A ray is an oriented line from its uv point to its st point: the light it carries
  travels from the st plane towards the uv plane, and a viewing ray looks from the uv side
  towards the st side.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ._quad import GeometryError, Quad
from ._types import F64

Centres = Literal["corner", "cell"]


def _tex_to_index(tex: F64, n: int, centres: Centres, flip: bool) -> F64:
    """Continuous sample index of texture coordinate ``tex`` along an axis of ``n``."""
    a, b = axis_affine(n, centres, flip)
    return tex * a + b


def axis_affine(n: int, centres: Centres, flip: bool) -> tuple[float, float]:
    """``(scale, offset)`` with ``index = tex * scale + offset`` along one sample axis."""
    if centres == "corner":
        scale, offset = (float(n - 1), 0.0) if n > 1 else (0.0, 0.0)
    elif centres == "cell":
        scale, offset = float(n), -0.5
    else:
        raise GeometryError(f"unknown sample-centre convention {centres!r}")
    if flip:  # index = scale * (1 - tex) + offset
        return -scale, scale + offset
    return scale, offset


@dataclass(frozen=True)
class LightSlab:
    """Two quadrilaterals plus the sample grid on each.

    ``uv_samples = (NU, NV)`` and ``st_samples = (NS, NT)`` in lightpack's order (count
    along the first texture coordinate first). The sample array of this slab has shape
    ``(NV, NU, NT, NS, C)``.
    """

    uv: Quad
    st: Quad
    uv_samples: tuple[int, int]
    st_samples: tuple[int, int]
    uv_centres: Centres = "corner"
    st_centres: Centres = "cell"
    name: str = "slab"

    def __post_init__(self) -> None:
        for label, n in (("uv_samples", self.uv_samples), ("st_samples", self.st_samples)):
            if len(n) != 2 or any(int(k) != k or k < 1 for k in n):
                raise GeometryError(f"{self.name}: {label} must be two positive integers, got {n}")
        object.__setattr__(self, "uv_samples", (int(self.uv_samples[0]), int(self.uv_samples[1])))
        object.__setattr__(self, "st_samples", (int(self.st_samples[0]), int(self.st_samples[1])))
        if self.uv.at_infinity and self.st.at_infinity:
            raise GeometryError(f"{self.name}: uv and st cannot both lie at infinity")
        if np.allclose(np.abs(self.uv.plane), np.abs(self.st.plane), atol=1e-12):
            raise GeometryError(f"{self.name}: uv and st quadrilaterals lie in the same plane")

    # -- shapes --------------------------------------------------------------------------
    @property
    def shape(self) -> tuple[int, int, int, int]:
        """``(NV, NU, NT, NS)``: leading shape of the sample array."""
        return (self.uv_samples[1], self.uv_samples[0], self.st_samples[1], self.st_samples[0])

    # -- index <-> texture ------------------------------------------------------------------
    def uv_index_affine(self) -> tuple[tuple[float, float], tuple[float, float]]:
        """``((scale_u, off_u), (scale_v, off_v))``: ``iu = u*scale_u + off_u`` etc."""
        return (
            axis_affine(self.uv_samples[0], self.uv_centres, False),
            axis_affine(self.uv_samples[1], self.uv_centres, False),
        )

    def st_index_affine(self) -> tuple[tuple[float, float], tuple[float, float]]:
        """``((scale_s, off_s), (scale_t, off_t))``: ``col = s*scale_s + off_s``, ``row``..."""
        return (
            axis_affine(self.st_samples[0], self.st_centres, False),
            axis_affine(self.st_samples[1], self.st_centres, True),
        )

    def uv_to_index(self, uv: ArrayLike) -> F64:
        """(..., 2) texture (u, v) -> (..., 2) continuous (iu, iv)."""
        a = np.asarray(uv, dtype=np.float64)
        (su, ou), (sv, ov) = self.uv_index_affine()
        return np.stack([a[..., 0] * su + ou, a[..., 1] * sv + ov], axis=-1)

    def st_to_index(self, st: ArrayLike) -> F64:
        """(..., 2) texture (s, t) -> (..., 2) continuous (col, row)."""
        a = np.asarray(st, dtype=np.float64)
        (ss, os_), (st_, ot) = self.st_index_affine()
        return np.stack([a[..., 0] * ss + os_, a[..., 1] * st_ + ot], axis=-1)

    def index_to_uv(self, iuv: ArrayLike) -> F64:
        """(..., 2) (iu, iv) -> (u, v). Single-sample axes map to the quad's centre."""
        a = np.asarray(iuv, dtype=np.float64)
        out = []
        for k, (sc, off) in enumerate(self.uv_index_affine()):
            out.append((a[..., k] - off) / sc if sc != 0 else np.full(a.shape[:-1], 0.5))
        return np.stack(out, axis=-1)

    def index_to_st(self, icr: ArrayLike) -> F64:
        """(..., 2) (col, row) -> (s, t)."""
        a = np.asarray(icr, dtype=np.float64)
        out = []
        for k, (sc, off) in enumerate(self.st_index_affine()):
            out.append((a[..., k] - off) / sc if sc != 0 else np.full(a.shape[:-1], 0.5))
        return np.stack(out, axis=-1)

    # -- rays <-> uvst ----------------------------------------------------------------------
    def uvst_to_rays(self, uvst: ArrayLike) -> tuple[F64, F64]:
        """(..., 4) texture (u, v, s, t) -> oriented lines as homogeneous endpoint pairs.

        Returns ``(X_uv, X_st)``, each (..., 4), canonical representatives (``w >= 0``).
        The ray's direction is ``X_uv.w * X_st.xyz - X_st.w * X_uv.xyz``.
        """
        q = np.asarray(uvst, dtype=np.float64)
        return self.uv.tex_to_xyzw(q[..., :2]), self.st.tex_to_xyzw(q[..., 2:4])

    def uvst_to_origin_dir(self, uvst: ArrayLike) -> tuple[F64, F64]:
        """(..., 4) -> ``(origin, unit direction)`` in 3D. The origin is the uv point, or
        the st point when the uv plane is at infinity."""
        X_uv, X_st = self.uvst_to_rays(uvst)
        d = X_uv[..., 3:4] * X_st[..., :3] - X_st[..., 3:4] * X_uv[..., :3]
        d = d / np.linalg.norm(d, axis=-1, keepdims=True)
        origin = X_st[..., :3] / X_st[..., 3:4] if self.uv.at_infinity else X_uv[..., :3] / X_uv[..., 3:4]
        return origin, d

    def rays_to_uvst(self, origin: ArrayLike, direction: ArrayLike) -> tuple[F64, NDArray[np.bool_]]:
        """Rays (origin + lambda * direction, any lambda) -> (..., 4) (u, v, s, t) and a mask.

        The mask is True where the line crosses both quadrilaterals and is oriented from uv
        towards st (it "faces the slab"). Origins may lie anywhere on the line, including on
        the uv plane.
        """
        o = np.asarray(origin, dtype=np.float64)
        d = np.asarray(direction, dtype=np.float64)
        o_h = np.concatenate([o, np.ones((*o.shape[:-1], 1))], axis=-1)
        d_h = np.concatenate([d, np.zeros((*d.shape[:-1], 1))], axis=-1)
        out = []
        signs = []
        for quad in (self.uv, self.st):
            a = o_h @ quad.plane
            b = d_h @ quad.plane
            X = b[..., None] * o_h - a[..., None] * d_h
            th = quad.xyzw_to_tex_h(X)
            with np.errstate(divide="ignore", invalid="ignore"):
                tex = th[..., :2] / th[..., 2:3]
            out.append(tex)
            signs.append((np.sign(th[..., 2]), a, b))
        (s_uv, a_uv, b_uv), (s_st, a_st, b_st) = signs
        orient = s_uv * s_st * (a_uv * b_st - a_st * b_uv)
        uvst = np.concatenate(out, axis=-1)
        finite = np.isfinite(uvst).all(axis=-1)
        mask = (
            finite
            & (orient > 0)
            & self.uv.contains_tex(np.where(finite[..., None], uvst[..., :2], 0))
            & self.st.contains_tex(np.where(finite[..., None], uvst[..., 2:], 0))
        )
        return np.where(finite[..., None], uvst, 0.0), mask

    # -- disparity orientation -------------------------------------------------------------
    def disparity_signs(self) -> tuple[float, float]:
        """``(sigma_col, sigma_row)``: st column/row shift per +1 step in iu/iv for a point
        beyond the st plane (positive disparity), as +1 or -1."""
        e_u, e_v = self.uv.axis_directions()
        e_s, e_t = self.st.axis_directions()
        (ss, _), (st_, _) = self.st_index_affine()
        e_col = e_s * np.sign(ss or 1.0)
        e_row = e_t * np.sign(st_ or -1.0)
        sc = float(np.sign(np.dot(e_u, e_col)) or 1.0)
        sr = float(np.sign(np.dot(e_v, e_row)) or 1.0)
        return sc, sr

    def disparity_row_ratio(self) -> float:
        """St rows a scene point moves per uv row step, over the st columns it moves per uv
        column step, at the quads' centres: ``(dv / dt) / (du / ds)`` with ``du``, ``dv`` the
        world length of one uv index step and ``ds``, ``dt`` of one st pixel. 1 for square
        sampling; 0.5 for a uv grid twice as wide as high (same counts) over a square st
        image. A disparity ``D`` (st columns per uv column step) moves a point by
        ``D * disparity_row_ratio()`` rows per uv row step, which keeps one ``D`` one depth
        on both axes (exact for parallel planes). 1 where a plane is at infinity or an
        axis has a single sample."""
        if self.uv.at_infinity or self.st.at_infinity:
            return 1.0
        (su, _), (sv, _) = self.uv_index_affine()
        (ss, _), (st_, _) = self.st_index_affine()
        if 0.0 in (su, sv, ss, st_):
            return 1.0

        def lengths(q: Quad) -> tuple[float, float]:
            c = q.tex.mean(axis=0)
            h = 1e-4 * max(np.ptp(q.tex[:, 0]), np.ptp(q.tex[:, 1]))
            out = []
            for d in (np.array([h, 0.0]), np.array([0.0, h])):
                p1, p0 = q.tex_to_xyzw(c + d), q.tex_to_xyzw(c - d)
                out.append(float(np.linalg.norm(p1[:3] / p1[3] - p0[:3] / p0[3])) / (2 * h))
            return out[0], out[1]

        (lu, lv), (ls, lt) = lengths(self.uv), lengths(self.st)
        du, dv, ds, dt = lu / abs(su), lv / abs(sv), ls / abs(ss), lt / abs(st_)
        return float((dv / dt) / (du / ds))

    def disparity_steps(self) -> tuple[float, float]:
        """``(col_step, row_step)``: st column and row shift per +1 step in iu and iv for
        a unit disparity: :meth:`disparity_signs` with the row scaled by
        :meth:`disparity_row_ratio`."""
        sc, sr = self.disparity_signs()
        return sc, sr * self.disparity_row_ratio()

    def to_dict(self) -> dict[str, object]:
        """The ``info --json`` form: uv/st corners, texture coords and sample counts."""
        return {
            "name": self.name,
            "uv": self.uv.corners_xyzw.tolist(),
            "st": self.st.corners_xyzw.tolist(),
            "uv_tex": self.uv.tex.tolist(),
            "st_tex": self.st.tex.tolist(),
            "uv_samples": list(self.uv_samples),
            "st_samples": [self.st_samples[1], self.st_samples[0]],
            "uv_centres": self.uv_centres,
            "st_centres": self.st_centres,
        }

    @classmethod
    def from_dict(cls, d: dict[str, object]) -> LightSlab:
        name = str(d.get("name", "slab"))
        st_samples = list(d["st_samples"])  # type: ignore[call-overload]
        return cls(
            uv=Quad(d["uv"], d["uv_tex"], name=f"{name} uv"),  # type: ignore[arg-type]
            st=Quad(d["st"], d["st_tex"], name=f"{name} st"),  # type: ignore[arg-type]
            uv_samples=tuple(d["uv_samples"]),  # type: ignore[arg-type]
            st_samples=(int(st_samples[1]), int(st_samples[0])),
            uv_centres=d.get("uv_centres", "corner"),  # type: ignore[arg-type]
            st_centres=d.get("st_centres", "cell"),  # type: ignore[arg-type]
            name=name,
        )
