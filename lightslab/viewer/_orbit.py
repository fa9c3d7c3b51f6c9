"""Camera paths that stay inside a light field's set of lines."""

from __future__ import annotations

import numpy as np

from lightslab.lightfield import F64, LightField, PinholeCamera, SampleSource, look_at

from ._render import RenderError


def _centroid(X: F64) -> F64:
    return X[:3] / X[3]


def _fit_focal(eye: F64, T: F64, corners: F64, size: int) -> float:
    """Focal length (px) so that ``corners`` (N, 3) just fit a ``size`` square image."""
    R = T[:3, :3]
    p = (corners - eye) @ R
    tan_max = np.max(np.abs(p[:, :2]) / np.maximum(p[:, 2:3], 1e-9))
    return 0.5 * size / (1.08 * max(tan_max, 1e-6))


def orbit_cameras(lf: LightField | SampleSource, frames: int, size: int = 256) -> list[PinholeCamera]:
    """``frames`` square pinhole cameras of ``size`` pixels (only ``lf.slabs`` is read: a
    light field or any sample source, such as a ``.lfz``'s).

    One finite slab: a circle on the uv plane (radius 30 % of the uv quad's half-extent)
    looking at the st quad's centre. Several slabs: a circle through the slabs' uv
    centroids around the common centre of their st quads. "Up" is the st planes' +t.
    """
    slabs = [s for s in lf.slabs if not s.uv.at_infinity and not s.st.at_infinity]
    if not slabs:
        raise RenderError("orbit needs at least one slab with finite uv and st planes")
    st_c = np.array([_centroid(s.st.centroid_xyzw()) for s in slabs])
    uv_c = np.array([_centroid(s.uv.centroid_xyzw()) for s in slabs])
    up = np.mean([s.st.axis_directions()[1] for s in slabs], axis=0)
    up /= np.linalg.norm(up)
    c = (size - 1) / 2.0
    cams = []
    angles = np.linspace(0.0, 2 * np.pi, frames, endpoint=False)
    if len(slabs) == 1:
        s = slabs[0]
        e_u, e_v = s.uv.axis_directions()
        uv_pts = s.uv.corners_xyzw[:, :3] / s.uv.corners_xyzw[:, 3:4]
        radius = 0.3 * 0.5 * min(np.ptp(uv_pts @ e_u), np.ptp(uv_pts @ e_v))
        st_pts = s.st.corners_xyzw[:, :3] / s.st.corners_xyzw[:, 3:4]
        for a in angles:
            eye = uv_c[0] + radius * (np.cos(a) * e_u + np.sin(a) * e_v)
            T = look_at(eye, st_c[0], up)
            f = _fit_focal(eye, T, st_pts, size)
            cams.append(PinholeCamera(f, f, c, c, size, size, T))
        return cams
    centre = st_c.mean(axis=0)
    rel = uv_c - centre
    normal = np.linalg.svd(rel - rel.mean(axis=0))[2][-1]
    if abs(normal @ up) < 0.5:
        normal = up
    radius = 0.9 * float(np.mean(np.linalg.norm(rel - np.outer(rel @ normal, normal), axis=1)))
    a0 = rel[0] - (rel[0] @ normal) * normal
    a0 /= np.linalg.norm(a0)
    b0 = np.cross(normal, a0)
    st_pts = np.concatenate([s.st.corners_xyzw[:, :3] / s.st.corners_xyzw[:, 3:4] for s in slabs])
    for a in angles:
        eye = centre + radius * (np.cos(a) * a0 + np.sin(a) * b0)
        T = look_at(eye, centre, up)
        f = _fit_focal(eye, T, st_pts, size)
        cams.append(PinholeCamera(f, f, c, c, size, size, T))
    return cams
