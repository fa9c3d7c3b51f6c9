"""Depth-corrected rendering benchmark: the Lego Knights hold-out.

Keep every second row and column of the 17 x 17 Lego Knights views (a 9 x 9 slab), render the
withheld views at their fractional uv positions, compare with the photographs: PSNR over all
withheld views (from their pooled mean squared error) and the worst view, for the paper's
fixed focal plane (``uv``, ``uvst``) and for mode ``depth`` with the estimated disparity.
Each estimator knob (sweep steps, aggregation, radius, refinement) is one row: accuracy
against the estimation time. Frame times (``render_uv_view`` of a withheld view and a
256 x 256 pinhole camera between uv samples) are medians over repeated frames, given as a
ratio to ``uvst`` measured in the same run, in interleaved rounds (each timed run renders 10
frames).

``--quick`` (about a minute): the central 9 x 9 views only (5 x 5 kept), two knob rows.
``--sim``: also the simulated-scene and mipmap rows of ``_depth_sim.py`` / ``_depth_mipmap.py``
when those modules exist.

    .venv/bin/python benchmarks/depth.py [--json out/bench/depth.json] [--quick] [--sim]
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import json
import os
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from _timing import Timing, time_runs
from rich.console import Console
from rich.table import Table

from lightslab.lightfield import LightField, LightSlab, PinholeCamera, SlabDepth, look_at
from lightslab.lightfield.formats import load_lightfield
from lightslab.viewer import estimate_depth, render_camera, render_uv_view

REPO = Path(__file__).resolve().parents[1]
FRAMES_PER_RUN = 10
DEFAULT_KNOBS: dict[str, Any] = {"n_steps": 33, "radius": 2, "aggregation": "guided", "refine": True}
# (row name, knobs over the defaults)
FULL_ROWS: list[tuple[str, dict[str, Any]]] = [
    ("default (33 steps, guided r2, refined)", {}),
    ("17 steps", {"n_steps": 17}),
    ("9 steps", {"n_steps": 9}),
    ("no refinement", {"refine": False}),
    ("guided r4", {"radius": 4}),
    ("guided r8", {"radius": 8}),
    ("box 7 x 7", {"aggregation": "box", "radius": 3}),
    ("no aggregation", {"aggregation": "none"}),
]
QUICK_ROWS: list[tuple[str, dict[str, Any]]] = [
    ("default (33 steps, guided r2, refined)", {}),
    ("9 steps, no refinement", {"n_steps": 9, "refine": False}),
]


def datasets_dir() -> Path:
    env = os.environ.get("LIGHTSLAB_DATA")
    return Path(env) if env else REPO.parent / "shared" / "datasets"


def holdout(lego: LightField, quick: bool) -> tuple[LightField, np.ndarray, list[tuple[int, int]]]:
    """The kept slab (every second row/column), all photographs, and the withheld (row, col)
    positions in the kept slab's frame of the photographs' grid (row, col of the 17 x 17)."""
    samples = lego.sample_array(0)
    if quick:
        samples = samples[4:13, 4:13]  # central 9 x 9 views: 5 x 5 kept
    s0 = lego.slabs[0]
    kept = np.ascontiguousarray(samples[::2, ::2])
    n = samples.shape[0]
    # a crop's kept views span part of the uv quad: rebuild the quad on that sub-range
    uv = _sub_quad(s0, 4, 12) if quick else s0.uv
    slab = LightSlab(uv, s0.st, (kept.shape[1], kept.shape[0]), s0.st_samples, s0.uv_centres, s0.st_centres)
    withheld = [(r, c) for r in range(n) for c in range(n) if r % 2 or c % 2]
    return LightField([slab], [kept]), samples, withheld


def _sub_quad(slab: LightSlab, lo: int, hi: int) -> Any:
    """The uv quadrilateral spanning uv samples lo..hi (both axes) of ``slab``."""
    from lightslab.lightfield import Quad

    idx = np.array([[lo, lo], [hi, lo], [hi, hi], [lo, hi]], float)
    X = slab.uv.tex_to_xyzw(slab.index_to_uv(idx))
    return Quad(X, [[0, 0], [1, 0], [1, 1], [0, 1]], "uv")


def psnr_rows(
    lf: LightField, photos: np.ndarray, withheld: list[tuple[int, int]], mode: str, depth: SlabDepth | None
) -> dict[str, Any]:
    mse = []
    for r, c in withheld:
        img = render_uv_view(lf, r / 2, c / 2, 0, mode, depth=depth)
        mse.append(float(np.mean((img.astype(np.float64) - photos[r, c]) ** 2)))
    m = np.asarray(mse)
    worst = int(np.argmax(m))
    return {
        "psnr_db": float(10 * np.log10(255**2 / m.mean())),
        "worst_db": float(10 * np.log10(255**2 / m[worst])),
        "worst_view_rc": list(withheld[worst]),
        "per_view_mse": mse,
    }


def frame_times(lf: LightField, depth: SlabDepth, frames: int) -> dict[str, Timing]:
    """Median frame times of a withheld uv view and of a pinhole camera between uv samples."""
    nv, nu = lf.slabs[0].shape[:2]
    row, col = (nv - 1) / 2 + 0.5, (nu - 1) / 2 + 0.5
    eye = lf.slabs[0].uv.tex_to_xyzw(lf.slabs[0].index_to_uv(np.array([col, row])))
    eye = eye[:3] / eye[3]
    cam = PinholeCamera(
        316.0, 316.0, 127.5, 127.5, 256, 256, look_at(eye, eye + np.array([0.0, 0.0, 1.0]), up=[0, -1, 0])
    )
    fns: dict[str, Callable[[], object]] = {}
    for mode in ("uvst", "depth"):
        fns[f"uv_{mode}"] = lambda m=mode: render_uv_view(lf, row, col, 0, m, depth=depth)
        fns[f"camera_{mode}"] = lambda m=mode: render_camera(lf, cam, m, depth=depth)
    for fn in fns.values():  # compile and warm caches outside the timings
        fn()
    # interleaved rounds: each round times every case once (several frames a run: a
    # 256 x 256 frame is a few clock ticks on some machines), so a change in the machine's
    # load moves the baseline and the case alike
    runs: dict[str, list[float]] = {k: [] for k in fns}
    for _ in range(frames):
        for key, fn in fns.items():
            t = time_runs(lambda f=fn: [f() for _ in range(FRAMES_PER_RUN)], 1, 0)
            runs[key].append(t.runs_s[0] / FRAMES_PER_RUN)
    return {k: Timing(tuple(v)) for k, v in runs.items()}


def sim_rows(quick: bool, console: Console) -> dict[str, list[dict[str, Any]]]:
    here = Path(__file__).resolve().parent
    out: dict[str, list[dict[str, Any]]] = {}
    for mod, fn in (("_depth_sim", "sim_rows"), ("_depth_mipmap", "mipmap_rows")):
        if not (here / f"{mod}.py").is_file():
            console.print(f"[yellow]--sim: benchmarks/{mod}.py is not there yet; skipped[/yellow]")
            continue
        out[mod] = list(getattr(importlib.import_module(mod), fn)(quick))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--json", type=Path, help="write results as JSON here")
    ap.add_argument("--quick", action="store_true", help="central 9 x 9 views, two knob rows")
    ap.add_argument("--sim", action="store_true", help="also the simulated-scene and mipmap rows")
    ap.add_argument("--frames", type=int, default=0, help="timed runs of 10 frames (default 20, quick 8)")
    args = ap.parse_args()
    console = Console()
    frames = args.frames or (8 if args.quick else 20)
    lego_dir = datasets_dir() / "lego-knights-17x17"
    if not lego_dir.is_dir():
        raise SystemExit(f"benchmarks/depth.py: Lego Knights not found at {lego_dir} (set LIGHTSLAB_DATA)")
    lf, photos, withheld = holdout(load_lightfield(lego_dir), args.quick)
    nv, nu = lf.slabs[0].shape[:2]
    console.print(f"Lego Knights hold-out: {nv} x {nu} kept views, {len(withheld)} withheld")

    rows: list[dict[str, Any]] = []
    for mode in ("uv", "uvst"):
        res = psnr_rows(lf, photos, withheld, mode, None)
        rows.append({"method": f"{mode} (fixed focal plane)", "knobs": {}, "estimate_s": 0.0, **res})
    # compile the estimator's kernels outside the timings
    estimate_depth(lf, progress=False, n_steps=3, d_range=(-1.0, 1.0))
    default_depth: SlabDepth | None = None
    for name, over in QUICK_ROWS if args.quick else FULL_ROWS:
        knobs = {**DEFAULT_KNOBS, **over}
        t0 = time.perf_counter()
        depth = estimate_depth(lf, progress=True, **knobs)
        est_s = time.perf_counter() - t0
        res = psnr_rows(lf, photos, withheld, "depth", depth)
        rows.append({"method": f"depth: {name}", "knobs": knobs, "estimate_s": est_s, **res})
        default_depth = default_depth or depth
    assert default_depth is not None
    times = frame_times(lf, default_depth, frames)
    timing = {
        k: {
            "median_ms": t.median_ms,
            "spread": t.spread,
            "ratio_to_uvst": t.ratio_to(times[k.rsplit("_", 1)[0] + "_uvst"]),
        }
        for k, t in times.items()
    }
    uvst_mse = np.asarray(rows[1]["per_view_mse"])
    for row in rows:
        gain = 10 * np.log10(uvst_mse / np.asarray(row["per_view_mse"]))
        row["min_gain_vs_uvst_db"] = float(gain.min())
    result: dict[str, Any] = {
        "dataset": str(lego_dir),
        "quick": args.quick,
        "kept_views": [nv, nu],
        "withheld_views": len(withheld),
        "frames": frames,
        "rows": rows,
        "frame_time": timing,
        "target": {"psnr_db": 34.0, "frame_time_ratio": 3.0},
    }
    if args.sim:
        result["sim"] = sim_rows(args.quick, console)
        for mod, srows in result["sim"].items():
            if not srows:
                continue
            t = Table(title=mod)
            keys = list(dict.fromkeys(key for srow in srows for key in srow))  # rows may differ
            for key in keys:
                t.add_column(str(key))
            for srow in srows:
                t.add_row(
                    *[f"{v:.3g}" if isinstance(v, float) else str(v) for v in (srow.get(k, "") for k in keys)]
                )
            console.print(t)
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(result, indent=2))

    ft = Table(title="frame time (median ms; ratio to uvst in this run)")
    for col in ("view", "uvst ms", "depth ms", "depth / uvst"):
        ft.add_column(col, justify="right")
    for view in ("uv", "camera"):
        ft.add_row(
            f"{view} 256 x 256",
            f"{timing[f'{view}_uvst']['median_ms']:.2f}",
            f"{timing[f'{view}_depth']['median_ms']:.2f}",
            f"{timing[f'{view}_depth']['ratio_to_uvst']:.2f}",
        )
    console.print(ft)
    table = Table(
        title=f"Lego Knights hold-out ({len(withheld)} withheld views){' (quick)' if args.quick else ''}"
    )
    for col in ("method", "PSNR dB", "worst dB (view r,c)", "min gain vs uvst dB", "estimate s"):
        table.add_column(col, justify="right" if col != "method" else "left")
    for row in rows:
        table.add_row(
            row["method"],
            f"{row['psnr_db']:.2f}",
            f"{row['worst_db']:.2f} ({row['worst_view_rc'][0]},{row['worst_view_rc'][1]})",
            f"{row['min_gain_vs_uvst_db']:+.2f}",
            f"{row['estimate_s']:.1f}",
        )
    console.print(table)


if __name__ == "__main__":
    main()
