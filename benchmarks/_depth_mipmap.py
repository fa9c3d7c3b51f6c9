"""4D mipmap figures for ``benchmarks/depth.py --sim``: minified views of the
simulated scene against a supersampled ground truth, with and without the mipmap.

The light field is ``_depth_sim``'s ideal slab of the default scene. Each camera looks
along the slab axis from beyond the uv plane (1000 mm and 2000 mm from the st plane; the
slab's uv plane is 500 mm from st) with a focal length chosen so that the st quadrilateral
spans ``NS / m`` pixels, the frame exactly: ``m`` st samples per pixel, the minification.

* **truth**: MuJoCo renders of the same camera at 4 x the resolution, box-downsampled
  (4 x 4 pixel means); also at 8 x (at 4 x, fine texture can still alias in the truth);
* **aliasing error**: PSNR (dB) over the frame of ``render_camera(lf, cam, "uvst")``
  without and with ``mipmap=`` (the 4D mipmap, ``lightslab.viewer._mipmap``), and of the
  light field rendered at 4 x and box-downsampled (the best this light field gives with
  brute-force supersampling). Against MuJoCo the light field's own error between uv samples
  (uvst, focal plane on st: off-plane content ghosts) dominates, so ``psnr_lf4x_db`` also
  compares each render with that supersampled light-field render: the aliasing alone;
* **cost**: median frame time with the mipmap as a ratio to the frame without (same run,
  ``time_runs``; ``ratio_min`` the ratio of the fastest runs, less moved by other load),
  also for a magnified view (level 0 only: the footprint's overhead), the build time of the
  whole pyramid and its size.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
from _depth_sim import rows_main, sim_scene
from _timing import time_runs

from lightslab.lightfield import LightField, PinholeCamera, look_at
from lightslab.simulation import SimRig, render_ground_truth_view
from lightslab.viewer import build_mipmap, render_camera

NA = "-"


def far_camera(lf: LightField, dist_mm: float, m: float, scale: int = 1) -> PinholeCamera:
    """On the slab axis, ``dist_mm`` from the st plane on the uv side, st spanning the frame
    at ``m`` st samples per pixel; ``scale`` times the resolution (same view)."""
    slab = lf.slabs[0]
    ns = slab.st_samples[0]
    corners = slab.st.tex_to_xyzw(np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]]))
    corners = corners[:, :3] / corners[:, 3:]
    width_mm = float(np.linalg.norm(corners[1] - corners[0]))
    centre = slab.st.tex_to_xyzw(np.array([0.5, 0.5]))
    centre = centre[:3] / centre[3]
    n = slab.st.plane[:3] / np.linalg.norm(slab.st.plane[:3])
    uvc = slab.uv.tex_to_xyzw(np.array([0.5, 0.5]))
    uvc = uvc[:3] / uvc[3]
    if np.dot(uvc - centre, n) < 0:
        n = -n  # towards the uv side
    w = max(8, round(ns / m)) * scale
    f = w * dist_mm / width_mm
    up = corners[2] - corners[0]  # +t: up in the image
    # a small offset off the axis: not exactly on a uv sample
    eye = centre + n * dist_mm + 0.013 * width_mm * (corners[1] - corners[0]) / width_mm
    return PinholeCamera(f, f, (w - 1) / 2, (w - 1) / 2, w, w, look_at(eye, eye - n, up=up))


def box_down(img: np.ndarray, k: int) -> np.ndarray:
    h, w = img.shape[0] // k, img.shape[1] // k
    return img.astype(np.float64).reshape(h, k, w, k, -1).mean(axis=(1, 3))


def _psnr(a: np.ndarray, b: np.ndarray) -> float:
    mse = float(np.mean((a.astype(np.float64) - b) ** 2))
    return float("inf") if mse == 0 else float(10 * np.log10(255.0**2 / mse))


def _row(figure: str, case: str, **vals: Any) -> dict[str, Any]:
    row: dict[str, Any] = {"figure": figure, "case": case}
    for key in ("minification", "psnr_4x_db", "psnr_8x_db", "psnr_lf4x_db", "ms", "ratio",
                "ratio_min", "seconds", "mb"):
        row[key] = vals.get(key, NA)
    return row


def mipmap_rows(quick: bool) -> list[dict[str, Any]]:
    """The mipmap rows (module docstring)."""
    rig: SimRig
    rig, lf, _ = sim_scene(quick)
    t0 = time.perf_counter()
    mm = build_mipmap(lf)
    build_s = time.perf_counter() - t0
    rows = [_row("mipmap build", f"{mm.n_uv_levels} uv x {mm.n_st_levels} st levels",
                 seconds=build_s, mb=mm.extra_bytes / 1e6)]
    frames = 5 if quick else 15
    cases = [(1000.0, m) for m in ((2, 4) if quick else (2, 4, 8))] + [(2000.0, 4)]
    for dist, m in cases:
        cam = far_camera(lf, dist, m)
        truth4 = box_down(render_ground_truth_view(rig, far_camera(lf, dist, m, 4)), 4)
        truth8 = box_down(render_ground_truth_view(rig, far_camera(lf, dist, m, 8)), 8)
        plain = render_camera(lf, cam, "uvst")
        pre = render_camera(lf, cam, "uvst", mipmap=mm)
        brute = box_down(render_camera(lf, far_camera(lf, dist, m, 4), "uvst"), 4)
        t_plain = time_runs(lambda c=cam: render_camera(lf, c, "uvst"), frames, 2)
        t_mm = time_runs(lambda c=cam: render_camera(lf, c, "uvst", mipmap=mm), frames, 2)
        cam4 = far_camera(lf, dist, m, 4)
        t_brute = time_runs(lambda c=cam4: box_down(render_camera(lf, c, "uvst"), 4), frames, 1)
        where = f"{dist:.0f} mm, {cam.width} px"
        fig = "minified view vs supersampled truth"
        rows.append(_row(fig, f"uvst, no mipmap ({where})", minification=float(m),
                         psnr_4x_db=_psnr(plain, truth4), psnr_8x_db=_psnr(plain, truth8),
                         psnr_lf4x_db=_psnr(plain, brute), ms=t_plain.median_ms, ratio=1.0,
                         ratio_min=1.0))
        rows.append(_row(fig, f"uvst, mipmap ({where})", minification=float(m),
                         psnr_4x_db=_psnr(pre, truth4), psnr_8x_db=_psnr(pre, truth8),
                         psnr_lf4x_db=_psnr(pre, brute), ms=t_mm.median_ms,
                         ratio=t_mm.ratio_to(t_plain), ratio_min=t_mm.min_s / t_plain.min_s))
        rows.append(_row(fig, f"uvst at 4x, box-downsampled ({where})", minification=float(m),
                         psnr_4x_db=_psnr(brute, truth4), psnr_8x_db=_psnr(brute, truth8),
                         ms=t_brute.median_ms, ratio=t_brute.ratio_to(t_plain),
                         ratio_min=t_brute.min_s / t_plain.min_s))
    # a magnified view (0.5 st samples per pixel): level 0 only, the footprint's overhead
    cam = far_camera(lf, 1000.0, 0.5)
    t_plain = time_runs(lambda: render_camera(lf, cam, "uvst"), frames, 2)
    t_mm = time_runs(lambda: render_camera(lf, cam, "uvst", mipmap=mm), frames, 2)
    rows.append(_row("mipmap cost, magnified view", f"1000 mm, {cam.width} px", minification=0.5,
                     ms=t_mm.median_ms, ratio=t_mm.ratio_to(t_plain),
                     ratio_min=t_mm.min_s / t_plain.min_s))
    return rows


if __name__ == "__main__":
    rows_main(mipmap_rows, __doc__)
