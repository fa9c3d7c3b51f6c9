"""Pinhole cameras and the per-pixel (u, v, s, t) maps of section 5.

Conventions (OpenCV's, as in mrcal)
-----------------------------------
* Camera frame: x right, y down, z forward. ``T_world_cam`` maps camera coordinates to
  world coordinates: ``p_world = T_world_cam @ p_cam`` (4x4, homogeneous).
* Pixel ``(x, y) = (0, 0)`` is the *centre* of the top-left pixel; ``x`` runs along
  columns, ``y`` along rows. A pixel's ray passes through its centre.
* ``fx, fy, cx, cy`` are in pixels; translations in whatever unit the light field uses.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ._errors import LightslabError
from ._quad import GeometryError
from ._slab import LightSlab
from ._types import F64


class CameraError(LightslabError, ValueError):
    """A camera description that cannot be used; the message names the file."""


@dataclass(frozen=True)
class PinholeCamera:
    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int
    T_world_cam: F64

    def __post_init__(self) -> None:
        T = np.asarray(self.T_world_cam, dtype=np.float64)
        if T.shape != (4, 4) or not np.isfinite(T).all():
            raise CameraError("T_world_cam must be a finite 4x4 matrix")
        R = T[:3, :3]
        if not np.allclose(R.T @ R, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0:
            raise CameraError("T_world_cam's rotation block is not a proper rotation")
        if not np.allclose(T[3], [0, 0, 0, 1]):
            raise CameraError("T_world_cam's last row must be 0 0 0 1")
        if self.width < 1 or self.height < 1:
            raise CameraError("width and height must be positive")
        if not (self.fx > 0 and self.fy > 0):
            raise CameraError("fx and fy must be positive")
        object.__setattr__(self, "T_world_cam", T)

    @property
    def K(self) -> F64:
        return np.array([[self.fx, 0, self.cx], [0, self.fy, self.cy], [0, 0, 1.0]])

    @property
    def centre(self) -> F64:
        """Centre of projection in world coordinates."""
        return self.T_world_cam[:3, 3].copy()

    def pixel_directions(self) -> F64:
        """(H, W, 3) world ray directions through pixel centres (not normalised)."""
        x = (np.arange(self.width) - self.cx) / self.fx
        y = (np.arange(self.height) - self.cy) / self.fy
        d_cam = np.stack(np.broadcast_arrays(x[None, :], y[:, None], 1.0), axis=-1)
        return d_cam @ self.T_world_cam[:3, :3].T

    # -- files ----------------------------------------------------------------------------
    def to_json_dict(self) -> dict[str, Any]:
        return {
            "fx": self.fx,
            "fy": self.fy,
            "cx": self.cx,
            "cy": self.cy,
            "width": self.width,
            "height": self.height,
            "T_world_cam": self.T_world_cam.tolist(),
        }

    @classmethod
    def from_json_dict(cls, d: dict[str, Any], source: str = "<camera>") -> PinholeCamera:
        missing = [k for k in ("fx", "fy", "cx", "cy", "width", "height", "T_world_cam") if k not in d]
        if missing:
            raise CameraError(f"{source}: missing keys {missing}")
        try:
            return cls(
                fx=float(d["fx"]),
                fy=float(d["fy"]),
                cx=float(d["cx"]),
                cy=float(d["cy"]),
                width=int(d["width"]),
                height=int(d["height"]),
                T_world_cam=np.asarray(d["T_world_cam"], dtype=np.float64),
            )
        except (CameraError, ValueError, TypeError) as exc:
            raise CameraError(f"{source}: {exc}") from exc

    @classmethod
    def load(cls, path: str | Path) -> PinholeCamera:
        p = Path(path)
        try:
            d = json.loads(p.read_text())
        except FileNotFoundError as exc:
            raise CameraError(f"{p}: no such camera file") from exc
        except json.JSONDecodeError as exc:
            raise CameraError(f"{p}:{exc.lineno}: not valid JSON ({exc.msg})") from exc
        return cls.from_json_dict(d, source=str(p))

    def save(self, path: str | Path) -> None:
        Path(path).write_text(json.dumps(self.to_json_dict(), indent=2))


def look_at(
    eye: NDArray[np.floating[Any]] | list[float],
    target: NDArray[np.floating[Any]] | list[float],
    up: NDArray[np.floating[Any]] | list[float] = (0.0, -1.0, 0.0),  # type: ignore[assignment]
) -> F64:
    """``T_world_cam`` for a camera at ``eye`` looking at ``target``; ``up`` is the world
    direction that appears upwards in the image (the camera's -y)."""
    eye_ = np.asarray(eye, dtype=np.float64)
    z = np.asarray(target, dtype=np.float64) - eye_
    z /= np.linalg.norm(z)
    up_ = np.asarray(up, dtype=np.float64)
    x = np.cross(-up_, z)
    if np.linalg.norm(x) < 1e-12:
        raise GeometryError("look_at: up is parallel to the viewing direction")
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x, y, z, eye_
    return T


@dataclass(frozen=True)
class SlabPixelMap:
    """The per-camera projective maps from homogeneous pixels to one slab's coordinates.

    For pixel ``p = (x, y, 1)``: ``h_uv = A_uv @ p`` and ``h_st = A_st @ p`` are
    homogeneous texture coordinates, ``u = h_uv[0] / h_uv[2]`` etc. The pixel's ray is
    valid when ``sign(h_uv[2]) * sign(h_st[2]) * (g @ p) > 0`` (the line is oriented from
    uv towards st), ``sign(h_st[2]) * front_st < 0`` is False... see ``valid``. These are
    the paper's "two texture coordinate calculations per ray".
    """

    A_uv: F64
    A_st: F64
    g: F64
    a_st: float
    culled: bool


def slab_pixel_map(camera: PinholeCamera, slab: LightSlab) -> SlabPixelMap:
    """Compute :class:`SlabPixelMap` in float64.

    With ``C~ = (C, 1)`` the camera centre and ``d~(p) = (R K^-1 p, 0)``, the ray meets
    plane ``pi`` at ``X(p) = (pi.d~) C~ - (pi.C~) d~``, linear in ``p``.
    """
    C_h = np.append(camera.centre, 1.0)
    K_inv = np.array(
        [
            [1.0 / camera.fx, 0.0, -camera.cx / camera.fx],
            [0.0, 1.0 / camera.fy, -camera.cy / camera.fy],
            [0.0, 0.0, 1.0],
        ]
    )
    D = np.zeros((4, 3))
    D[:3] = camera.T_world_cam[:3, :3] @ K_inv
    mats = []
    ab = []
    for quad in (slab.uv, slab.st):
        a = float(C_h @ quad.plane)
        N = (np.outer(C_h, quad.plane) - a * np.eye(4)) @ D
        mats.append(quad.M_inv @ N)
        ab.append((a, quad.plane @ D))
    (a_uv, beta_uv), (a_st, beta_st) = ab
    g = a_uv * beta_st - a_st * beta_uv
    # Back-facing: camera on the far side of the st plane from the uv plane sees no valid
    # ray that also meets st in front of it.
    uv_side = slab.__dict__.get("_uv_side_of_st")
    if uv_side is None:
        uv_side = float(slab.uv.centroid_xyzw() @ slab.st.plane)
        object.__setattr__(slab, "_uv_side_of_st", uv_side)
    culled = bool(a_st * uv_side < 0) or a_st == 0.0
    scale_uv = np.abs(mats[0]).max()
    scale_st = np.abs(mats[1]).max()
    return SlabPixelMap(
        A_uv=mats[0] / scale_uv,
        A_st=mats[1] / scale_st,
        g=g / max(np.abs(g).max(), 1e-300),
        a_st=float(np.sign(a_st)),
        culled=culled,
    )


def camera_uvst(camera: PinholeCamera, slab: LightSlab) -> tuple[F64, NDArray[np.bool_]]:
    """Reference (numpy, float64) per-pixel ``(u, v, s, t)`` (H, W, 4) and validity mask.

    Valid means: the pixel's ray crosses both quadrilaterals, is oriented from uv towards
    st, and meets the st plane in front of the camera (or at infinity ahead of it).
    """
    m = slab_pixel_map(camera, slab)
    ys, xs = np.mgrid[0 : camera.height, 0 : camera.width].astype(np.float64)
    p = np.stack([xs, ys, np.ones_like(xs)], axis=-1)
    h_uv = p @ m.A_uv.T
    h_st = p @ m.A_st.T
    gp = p @ m.g
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = h_uv[..., :2] / h_uv[..., 2:3]
        st = h_st[..., :2] / h_st[..., 2:3]
    uvst = np.concatenate([uv, st], axis=-1)
    finite = np.isfinite(uvst).all(axis=-1)
    uvst = np.where(finite[..., None], uvst, 0.0)
    valid = (
        finite
        & (not m.culled)
        & (np.sign(h_uv[..., 2]) * np.sign(h_st[..., 2]) * gp > 0)
        & (np.sign(h_st[..., 2]) * m.a_st < 0)
        & slab.uv.contains_tex(uvst[..., :2])
        & slab.st.contains_tex(uvst[..., 2:])
    )
    return uvst, valid
