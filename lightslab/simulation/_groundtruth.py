"""Ground truth: ideal light slabs by sheared perspective (paper section 3.1, figure 5)
and ideal novel views of any pinhole camera.

Conventions
-----------
* Slabs and cameras are in **mm**. A slab made for turntable angle ``theta`` is expressed
  in the *object* (turntable) frame, which is the world frame rotated by ``theta`` about z;
  at ``theta = 0`` the two coincide. The camera poses used to render it are in the world.
* uv quad: the gantry plane (``y = -standoff``, through the centre of projection at
  pan = tilt = 0), ``u`` along +x, ``v`` up (+z). st quad: the plane through the object
  centre parallel to it, ``s`` along +x, ``t`` up. So for the sheared camera of a uv sample
  the image columns run along s and rows down t (row 0 at t = 1, the slab's st rows).
* Ground truth ignores the scene's effects: it is the ideal pinhole (optionally with the
  paper's aperture prefilter, a square aperture one uv cell wide focused on st).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from lightslab.lightfield import F64, U8, GeometryError, LightField, LightSlab, PinholeCamera, Quad

from ._config import RecipeConfig, SlabPlacement
from ._mjcf import DEG, rot_z
from ._rig import SimRig, view_from_camera


def slab_for_rig(rig: SimRig, uv_samples: tuple[int, int] = (16, 16),
                 st_samples: tuple[int, int] = (256, 256),
                 placement: SlabPlacement | None = None, turntable_deg: float = 0.0,
                 name: str | None = None) -> LightSlab:
    """The slab of the scene's placement (or ``placement``): uv = the gantry plane region
    of camera centres, st through the object centre; in the object frame (mm)."""
    p = placement or rig.scene.slab
    g = rig.rig.gantry
    # Centre of projection at x = y = pan = tilt = 0 (honours a COP offset).
    # The offset is in the tilt body's frame, which is the world's at home.
    C0 = np.array([0.0, -g.standoff_mm, 0.0]) + np.asarray(g.cop_offset_mm)
    x_lo, x_hi = p.uv_x_mm or g.x_travel_mm
    z_lo, z_hi = p.uv_y_mm or g.y_travel_mm
    uv = [[C0[0] + x_lo, C0[1], C0[2] + z_lo, 1], [C0[0] + x_hi, C0[1], C0[2] + z_lo, 1],
          [C0[0] + x_hi, C0[1], C0[2] + z_hi, 1], [C0[0] + x_lo, C0[1], C0[2] + z_hi, 1]]
    w, h = p.st_size_mm[0] / 2, p.st_size_mm[1] / 2
    sx, sz = p.st_centre_mm
    st = [[sx - w, 0, sz - h, 1], [sx + w, 0, sz - h, 1], [sx + w, 0, sz + h, 1],
          [sx - w, 0, sz + h, 1]]
    R = np.eye(4)
    R[:3, :3] = rot_z(-turntable_deg * DEG)
    tex = [[0, 0], [1, 0], [1, 1], [0, 1]]
    label = name or f"{rig.scene.name} turntable {turntable_deg:g} deg"
    return LightSlab(
        uv=Quad(np.asarray(uv) @ R.T, tex, name=f"{label} uv"),
        st=Quad(np.asarray(st) @ R.T, tex, name=f"{label} st"),
        uv_samples=(int(uv_samples[0]), int(uv_samples[1])),
        st_samples=(int(st_samples[0]), int(st_samples[1])),
        name=label,
    )


def sheared_camera(slab: LightSlab, uv: Sequence[float] | F64) -> PinholeCamera:
    """The sheared perspective camera (fig. 5) with its centre at texture point ``uv`` of
    the uv quad whose NS x NT image maps exactly onto the st quadrilateral: pixel centre
    (col, row) sees st sample (col, row) (``slab.st_to_index``), so the st corners fall on
    the image's outer corners. Needs a rectangular st quad; frame as the slab's."""
    st = slab.st
    if st.at_infinity or slab.uv.at_infinity:
        raise GeometryError(f"{slab.name}: sheared cameras need finite uv and st planes")
    P = st.tex_to_xyzw(np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0], [1.0, 1.0]]))
    P = P[:, :3] / P[:, 3:4]
    e_s, e_t = P[1] - P[0], P[2] - P[0]
    if np.linalg.norm(P[3] - (P[0] + e_s + e_t)) > 1e-9 * np.linalg.norm(e_s):
        raise GeometryError(f"{slab.name}: st quad is not a parallelogram")
    if abs(np.dot(e_s, e_t)) > 1e-9 * np.linalg.norm(e_s) * np.linalg.norm(e_t):
        raise GeometryError(f"{slab.name}: st quad is not a rectangle (a pinhole has no skew)")
    Ch = slab.uv.tex_to_xyzw(np.asarray(uv, dtype=np.float64))
    C = Ch[:3] / Ch[3]
    x = e_s / np.linalg.norm(e_s)
    y = -e_t / np.linalg.norm(e_t)
    z = np.cross(x, y)
    D = float(np.dot(z, P[0] - C))
    if D <= 0:
        raise GeometryError(f"{slab.name}: the st quad appears mirrored from the uv side")
    (ss, os_), (st_, ot) = slab.st_index_affine()
    fx = ss * D / np.linalg.norm(e_s)
    fy = -st_ * D / np.linalg.norm(e_t)
    cx = os_ - fx * float(np.dot(x, P[0] - C)) / D
    cy = ot - fy * float(np.dot(y, P[0] - C)) / D
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x, y, z, C
    NS, NT = slab.st_samples
    return PinholeCamera(float(fx), float(fy), float(cx), float(cy), NS, NT, T)


def _store_module() -> Any:
    """The light-field store (``LightFieldStore``), public name first."""
    from lightslab import lightfield  # public: no reach into its private _store

    return lightfield


def _object_to_world(turntable_deg: float) -> F64:
    T = np.eye(4)
    T[:3, :3] = rot_z(turntable_deg * DEG)
    return T


def render_ground_truth_view(rig: SimRig, camera: PinholeCamera) -> U8:
    """Ideal pinhole render (no effects) of ``camera`` (world frame, mm)."""
    return rig.render_pinhole(view_from_camera(camera))


def render_slab_image(rig: SimRig, slab: LightSlab, iv: int, iu: int,
                      turntable_deg: float = 0.0, prefilter: int = 0) -> U8:
    """The st image of uv sample (iu, iv): (NT, NS, 3) uint8. ``prefilter = k > 0``
    averages k x k sheared cameras over the uv cell (the paper's aperture prefilter)."""
    uv = slab.index_to_uv(np.array([iu, iv], dtype=np.float64))
    T_world_obj = _object_to_world(turntable_deg)
    if prefilter <= 0:
        offsets = np.zeros((1, 2))
    else:
        (su, _), (sv, _) = slab.uv_index_affine()
        g = (np.arange(prefilter) + 0.5) / prefilter - 0.5
        gu, gv = np.meshgrid(g / (su or 1.0), g / (sv or 1.0))
        offsets = np.stack([gu.ravel(), gv.ravel()], axis=-1)
    acc = None
    for d in offsets:
        cam = sheared_camera(slab, uv + d)
        cam = PinholeCamera(cam.fx, cam.fy, cam.cx, cam.cy, cam.width, cam.height,
                            T_world_obj @ cam.T_world_cam)
        img = render_ground_truth_view(rig, cam)
        if len(offsets) == 1:
            return img
        acc = img.astype(np.float32) if acc is None else acc + img
    assert acc is not None
    return np.clip(np.rint(acc / len(offsets)), 0, 255).astype(np.uint8)


def render_ideal_slab(
    rig: SimRig,
    uv_samples: tuple[int, int] = (16, 16),
    st_samples: tuple[int, int] = (256, 256),
    turntable_deg: Sequence[float] = (0.0,),
    placement: SlabPlacement | None = None,
    prefilter: int = 0,
    out: str | Path | None = None,
    progress: bool | Callable[[int, int], None] = False,
    overwrite: bool = False,
) -> LightField:
    """Render one ideal slab per turntable angle (fig. 5 sheared cameras) into a
    ``LightField`` (slabs in the object frame, mm). With ``out`` the images are also
    written, one by one, to a store (``LightFieldStore``; ``overwrite`` replaces an existing
    store there); ``progress`` shows a bar
    (True) or calls ``progress(done, total)``."""
    slabs = [slab_for_rig(rig, uv_samples, st_samples, placement, a) for a in turntable_deg]
    samples = [np.zeros((*s.shape, 3), dtype=np.uint8) for s in slabs]
    metadata: dict[str, Any] = {
        "source": "lightslab.simulation ideal slab (sheared perspective, fig. 5)",
        "scene": rig.scene.name, "units": "mm", "frame": "object (turntable)",
        "turntable_deg": [float(a) for a in turntable_deg], "prefilter": int(prefilter),
    }
    store = None
    if out is not None:
        store = _store_module().LightFieldStore.create(out, slabs, metadata, overwrite=overwrite)
    old = rig.joint_positions()["turntable"]
    total = sum(int(np.prod(s.shape[:2])) for s in slabs)
    bar = None
    if progress is True:
        from tqdm import tqdm

        bar = tqdm(total=total, desc="ideal slab", unit="img")
    done = 0
    try:
        for k, (slab, angle) in enumerate(zip(slabs, turntable_deg, strict=True)):
            rig.set_joint_positions({"turntable": float(angle) * DEG})
            NV, NU = slab.shape[:2]
            for iv in range(NV):
                for iu in range(NU):
                    img = render_slab_image(rig, slab, iv, iu, float(angle), prefilter)
                    samples[k][iv, iu] = img
                    if store is not None:
                        store.write_image(k, iv, iu, img, flush=False)
                    done += 1
                    if bar is not None:
                        bar.update(1)
                    elif callable(progress):
                        progress(done, total)
    finally:
        if store is not None:
            store.flush()
        if bar is not None:
            bar.close()
        rig.set_joint_positions({"turntable": old})
    return LightField(slabs=slabs, samples=samples, metadata=metadata)


def recipe_slab_args(recipe: RecipeConfig) -> dict[str, Any]:
    """Keyword arguments of :func:`render_ideal_slab` from a recipe."""
    return {"uv_samples": tuple(recipe.uv_samples), "st_samples": tuple(recipe.st_samples),
            "turntable_deg": list(recipe.turntable_deg), "placement": recipe.slab}
