"""True depth of the simulated scene from MuJoCo's depth buffer, and the true disparity of
every sample of an ideal slab (the reference for ``lightslab.viewer.estimate_depth``).

Conventions
-----------
* :func:`render_depth_view` returns, per pixel, the depth **along the camera's optical axis**
  (OpenCV z, forward) in **mm**, the same pixel grid as ``render_ground_truth_view`` (pixel
  (0, 0) the centre of the top-left pixel), ``inf`` where the ray meets nothing before the
  far clipping plane. MuJoCo linearises its depth buffer with the near/far planes
  (``model.vis.map.znear/zfar * model.stat.extent``).
* :func:`true_slab_points` renders the sheared camera of every uv sample (as
  ``render_slab_image`` does, no prefilter) and back-projects each st pixel: the scene point
  that sample sees, ``(NV, NU, NT, NS, 3)`` mm in the slab's (object) frame; NaN where
  nothing is hit.
* :func:`true_slab_depth` converts those points with ``lightslab.viewer.disparity_of_points``
  into a :class:`~lightslab.lightfield.SlabDepth` (st pixels per uv step, the renderer's
  convention) with confidence 1 where a point was hit, 0 elsewhere (disparity 0 there).
"""

from __future__ import annotations

import os
import weakref
from collections.abc import Sequence

import mujoco
import numpy as np

from lightslab.lightfield import F32, F64, LightSlab, PinholeCamera, SlabDepth
from lightslab.viewer import disparity_of_points

from ._groundtruth import sheared_camera
from ._rig import SimRig, principal_pixel, view_from_camera

MM_PER_M = 1000.0
_CV_FROM_MJ = np.diag([1.0, -1.0, -1.0])  # OpenCV camera axes from MuJoCo's (x, -y, -z)
_FAR_FRACTION = 0.999  # depths this close to the far plane count as "nothing hit"

_renderers: weakref.WeakKeyDictionary[SimRig, dict[tuple[int, int], mujoco.Renderer]] = (
    weakref.WeakKeyDictionary()
)


def _release_gl_context() -> None:
    # As SimRig's renders do: leave no EGL context bound to this thread (a context is
    # current in at most one thread; the rig's own renders make theirs current again).
    if os.environ.get("MUJOCO_GL") != "egl":
        return
    from mujoco import egl

    if egl.EGL_DISPLAY is not None:
        egl.EGL.eglMakeCurrent(egl.EGL_DISPLAY, egl.EGL.EGL_NO_SURFACE, egl.EGL.EGL_NO_SURFACE,
                               egl.EGL.EGL_NO_CONTEXT)


def _depth_renderer(rig: SimRig, width: int, height: int) -> mujoco.Renderer:
    per_rig = _renderers.setdefault(rig, {})
    r = per_rig.get((width, height))
    if r is None:
        if max(width, height) > rig.max_frame_px:
            raise ValueError(f"depth frame {width}x{height} exceeds the offscreen buffer "
                             f"({rig.max_frame_px}); build SimRig(max_frame_px=...)")
        r = mujoco.Renderer(rig.model, height=height, width=width)
        r.enable_depth_rendering()
        _release_gl_context()
        per_rig[(width, height)] = r
    return r


def close_depth_renderers(rig: SimRig) -> None:
    """Free the depth renderers made for ``rig`` (they also go when the rig is collected)."""
    for r in _renderers.pop(rig, {}).values():
        r.close()


def render_depth_view(rig: SimRig, camera: PinholeCamera) -> F32:
    """Depth along the optical axis (mm, float32 ``(H, W)``; ``inf``: nothing hit) of an
    ideal pinhole ``camera`` (world frame, mm), pixel-aligned with
    ``render_ground_truth_view(rig, camera)``."""
    view = view_from_camera(camera)
    m, d = rig.model, rig.data
    cid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_CAMERA, "view_cam")
    px, py = principal_pixel(view.cx, view.cy, view.width, view.height)
    m.cam_sensorsize[cid] = (view.width, view.height)
    m.cam_resolution[cid] = (view.width, view.height)
    m.cam_intrinsic[cid] = (view.fx, view.fy, px, py)
    d.cam_xpos[cid] = view.C_world_m
    d.cam_xmat[cid] = (np.asarray(view.R_world_cv) @ _CV_FROM_MJ).reshape(9)
    r = _depth_renderer(rig, view.width, view.height)
    r.update_scene(d, camera=cid)
    try:
        z_m = np.asarray(r.render(), dtype=np.float32)
    finally:
        _release_gl_context()
    far_m = m.vis.map.zfar * m.stat.extent
    z_mm = z_m * np.float32(MM_PER_M)
    z_mm[(z_m >= _FAR_FRACTION * far_m) | ~np.isfinite(z_m) | (z_m <= 0)] = np.inf
    return z_mm


def camera_points(camera: PinholeCamera, z_mm: F32) -> F64:
    """Back-project a depth map: ``(H, W, 3)`` points in the camera's world frame (mm), NaN
    where the depth is not finite."""
    h, w = z_mm.shape
    ys, xs = np.mgrid[0:h, 0:w].astype(np.float64)
    rays = np.stack([(xs - camera.cx) / camera.fx, (ys - camera.cy) / camera.fy, np.ones_like(xs)], -1)
    z = np.where(np.isfinite(z_mm), z_mm, np.nan).astype(np.float64)
    T = camera.T_world_cam
    return rays * z[..., None] @ T[:3, :3].T + T[:3, 3]


def true_slab_points(rig: SimRig, slab: LightSlab, turntable_deg: float = 0.0,
                     progress: bool = False) -> F64:
    """The scene point each sample of an ideal ``slab`` sees (module docstring): ``(NV, NU,
    NT, NS, 3)`` mm in the slab's (object) frame, NaN where nothing is hit."""
    from tqdm import tqdm

    from ._mjcf import DEG, rot_z

    nv, nu, nt, ns = slab.shape
    T_world_obj = np.eye(4)
    T_world_obj[:3, :3] = rot_z(turntable_deg * DEG)
    old = rig.joint_positions()["turntable"]
    rig.set_joint_positions({"turntable": float(turntable_deg) * DEG})
    out = np.empty((nv, nu, nt, ns, 3))
    try:
        with tqdm(total=nv * nu, desc="true depth", unit="view", disable=not progress) as bar:
            for iv in range(nv):
                for iu in range(nu):
                    uv = slab.index_to_uv(np.array([iu, iv], dtype=np.float64))
                    cam_obj = sheared_camera(slab, uv)
                    cam = PinholeCamera(cam_obj.fx, cam_obj.fy, cam_obj.cx, cam_obj.cy,
                                        cam_obj.width, cam_obj.height,
                                        T_world_obj @ cam_obj.T_world_cam)
                    # z along the optical axis is frame-free: back-project in the slab's frame
                    out[iv, iu] = camera_points(cam_obj, render_depth_view(rig, cam))
                    bar.update()
    finally:
        rig.set_joint_positions({"turntable": old})
    return out


def true_slab_depth(rig: SimRig, slab: LightSlab, turntable_deg: float = 0.0,
                    progress: bool = False, points: F64 | None = None) -> SlabDepth:
    """True disparity of every sample of an ideal ``slab`` (module docstring); ``points``
    reuses :func:`true_slab_points`' output."""
    X = true_slab_points(rig, slab, turntable_deg, progress) if points is None else points
    flat = X.reshape(-1, 3)
    hit = np.isfinite(flat).all(axis=1)
    disp = np.zeros(flat.shape[0])
    if hit.any():
        disp[hit] = disparity_of_points(slab, flat[hit])
    ok = hit & np.isfinite(disp)
    disp[~ok] = 0.0
    shape = slab.shape
    return SlabDepth(disp.reshape(shape).astype(np.float32), ok.reshape(shape).astype(np.float32))


def true_depths(rig: SimRig, slabs: Sequence[LightSlab], turntable_deg: Sequence[float],
                progress: bool = False) -> list[SlabDepth]:
    """:func:`true_slab_depth` of every slab of ``render_ideal_slab``'s light field."""
    return [true_slab_depth(rig, s, float(a), progress) for s, a in zip(slabs, turntable_deg, strict=True)]
