"""Simulated-scene figures for ``benchmarks/depth.py --sim``.

On the default simulated scene (``configs/scenes/default.yaml``, ideal pinhole, turntable 0),
an ideal slab (16 x 16 x 256 x 256; ``quick``: 8 x 8 x 128 x 128) over a square 500 x 500 mm
uv region (``PLACEMENT``) is rendered by sheared perspective and:

* **depth error**: ``estimate_depth`` (default knobs) against the true disparity from
  MuJoCo's depth buffer (``lightslab.simulation._depthtruth``, converted with
  ``disparity_of_points``), ``|estimate - truth|`` in st pixels per uv step: median and 90th
  percentile over every sample that sees a surface ("all"), over samples that are not black
  (max RGB > 24: the objects, not the velvet surround, "textured") and over samples the
  estimate trusts (confidence >= 0.5, "confident");
* **novel views between uv samples**: sheared cameras at uv positions midway between samples
  (``(iu + 0.5, iv + 0.5)``, spread over the grid) rendered with ``uvst`` (fixed focal plane
  on st), ``depth`` with the estimated disparity, and ``depth`` with the true disparity (the
  ceiling of depth correction), against MuJoCo's ground-truth render of the same camera:
  PSNR from the pooled MSE over the views, and the worst view; frame time (median of
  ``time_runs``) as a ratio to ``uvst`` measured in the same run.

Every row has the same keys (``-`` where a column does not apply), so ``depth.py`` can print
one table.
"""

from __future__ import annotations

import functools
import os
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

import numpy as np  # noqa: E402
from _timing import time_runs  # noqa: E402

from lightslab.lightfield import LightField, PinholeCamera, SlabDepth  # noqa: E402
from lightslab.simulation import (  # noqa: E402
    SimRig,
    SlabPlacement,
    render_ground_truth_view,
    render_ideal_slab,
    sheared_camera,
    true_slab_depth,
)
from lightslab.viewer import estimate_depth, render_camera  # noqa: E402

SCENE = REPO / "configs" / "scenes" / "default.yaml"
#: A square uv region (500 x 500 mm of the gantry's 1000 x 500 mm travel) over the scene's
#: square 250 x 250 mm st: the SlabDepth convention has one disparity for columns and rows,
#: which needs the same uv-step-to-st-pixel ratio along both (the full travel gives 2:1).
PLACEMENT = SlabPlacement(uv_x_mm=(-250.0, 250.0), uv_y_mm=(-250.0, 250.0))
TEXTURED_MIN_RGB = 24
NA = "-"


@functools.cache
def sim_scene(quick: bool) -> tuple[SimRig, LightField, SlabDepth]:
    """The rig, its ideal slab and the slab's true depth (cached: the mipmap rows reuse them)."""
    rig = SimRig(SCENE)
    uv, st = ((8, 8), (128, 128)) if quick else ((16, 16), (256, 256))
    lf = render_ideal_slab(rig, uv_samples=uv, st_samples=st, placement=PLACEMENT, progress=True)
    truth = true_slab_depth(rig, lf.slabs[0], progress=True)
    return rig, lf, truth


def midway_cameras(lf: LightField, n: int) -> list[tuple[tuple[float, float], PinholeCamera]]:
    """``n`` sheared cameras at uv index positions midway between samples, spread over the
    grid: ((iu, iv), camera)."""
    slab = lf.slabs[0]
    nv, nu = slab.shape[:2]
    rng = np.random.default_rng(18)
    cells = [(iu + 0.5, iv + 0.5) for iv in range(nv - 1) for iu in range(nu - 1)]
    pick = rng.choice(len(cells), size=min(n, len(cells)), replace=False)
    out = []
    for i in sorted(pick.tolist()):
        iu, iv = cells[i]
        out.append(((iu, iv), sheared_camera(slab, slab.index_to_uv(np.array([iu, iv])))))
    return out


def _psnr(mse: float) -> float:
    return float("inf") if mse == 0 else float(10 * np.log10(255.0**2 / mse))


def _row(figure: str, case: str, **vals: Any) -> dict[str, Any]:
    row: dict[str, Any] = {"figure": figure, "case": case}
    for key in ("median", "p90", "fraction", "psnr_db", "worst_db", "ms", "ratio", "seconds"):
        row[key] = vals.get(key, NA)
    return row


def depth_error_rows(lf: LightField, est: SlabDepth, truth: SlabDepth) -> list[dict[str, Any]]:
    err = np.abs(est.disparity - truth.disparity)
    hit = truth.confidence > 0
    textured = hit & (lf.sample_array(0)[..., :3].max(axis=-1) > TEXTURED_MIN_RGB)
    confident = hit & (est.confidence >= 0.5)
    rows = []
    for case, mask in (("all", hit), ("textured", textured), ("confident", confident)):
        e = err[mask]
        rows.append(_row("depth |error| (st px / uv step)", case,
                         median=float(np.median(e)) if e.size else float("nan"),
                         p90=float(np.percentile(e, 90)) if e.size else float("nan"),
                         fraction=float(mask.mean())))
    return rows


def novel_view_rows(rig: SimRig, lf: LightField, est: SlabDepth, truth: SlabDepth, n_views: int,
                    frames: int) -> list[dict[str, Any]]:
    cams = midway_cameras(lf, n_views)
    gts = [render_ground_truth_view(rig, cam).astype(np.float64) for _, cam in cams]
    cases = [("uvst", "uvst", None), ("depth (estimated)", "depth", [est]),
             ("depth (true disparity)", "depth", [truth])]
    # reference: the same camera on a uv sample (what uvst loses between samples)
    slab = lf.slabs[0]
    on = [sheared_camera(slab, slab.index_to_uv(np.floor(np.array(iuv)))) for iuv, _ in cams]
    on_mse = [float(np.mean((render_camera(lf, c, "uvst") - render_ground_truth_view(rig, c)) ** 2))
              for c in on]
    rows = [_row("novel view on a uv sample (reference)", "uvst", psnr_db=_psnr(float(np.mean(on_mse))),
                 worst_db=_psnr(max(on_mse)))]
    base_t = None
    for case, mode, depth in cases:
        mses = [float(np.mean((render_camera(lf, cam, mode, depth=depth) - gt) ** 2))
                for (_, cam), gt in zip(cams, gts, strict=True)]
        t = time_runs(lambda m=mode, d=depth, c=cams[0][1]: render_camera(lf, c, m, depth=d), frames, 2)
        base_t = base_t or t
        rows.append(_row("novel view between uv samples", case, psnr_db=_psnr(float(np.mean(mses))),
                         worst_db=_psnr(max(mses)), ms=t.median_ms, ratio=t.ratio_to(base_t)))
    return rows


def sim_rows(quick: bool) -> list[dict[str, Any]]:
    """The simulated-scene rows (module docstring)."""
    t0 = time.perf_counter()
    rig, lf, truth = sim_scene(quick)
    t_scene = time.perf_counter() - t0
    t0 = time.perf_counter()
    est = estimate_depth(lf, 0, progress=True)
    t_est = time.perf_counter() - t0
    nv, nu, nt, ns = lf.slabs[0].shape
    rows = [_row("scene", f"default, {nu} x {nv} x {ns} x {nt} ideal slab", seconds=t_scene),
            _row("estimate_depth", "default knobs", seconds=t_est)]
    rows += depth_error_rows(lf, est, truth)
    rows += novel_view_rows(rig, lf, est, truth, 6 if quick else 12, 5 if quick else 15)
    return rows


def rows_main(rows_fn: Callable[[bool], list[dict[str, Any]]], doc: str | None) -> None:
    """Command line of a row module run on its own: ``--quick``, ``--json PATH``; prints
    one line a row."""
    import argparse
    import json

    ap = argparse.ArgumentParser(description=doc)
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--json", type=Path)
    a = ap.parse_args()
    result = rows_fn(a.quick)
    for r in result:
        print("  ".join(f"{v:.3f}" if isinstance(v, float) else str(v) for v in r.values()))
    if a.json:
        a.json.write_text(json.dumps(result, indent=1))


if __name__ == "__main__":
    rows_main(sim_rows, __doc__)
