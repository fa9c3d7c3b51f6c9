"""Calibration accuracy against time (issue 5).

1. Keystone reprojection, per filter: ms per 640x480 capture onto a 256x256 st grid, PSNR
   against the exact st image (a texture on the st plane imaged by an exact inverse
   render), and the cost of cv2.remap's 1/32 px positions (fast vs exact float64 path).
   With ``--sim``: PSNR against the simulation's ideal sheared-perspective slab too.
2. Number of board poses (10, 20, 50, 100): mrcal solve time, true projection error and
   mrcal's reported uncertainty (corner-level simulation, iid noise).
3. Lens model: solve time and true projection error per model.

Speeds are ratios against a baseline measured in the same run (bilinear cv2 remap; the
10-pose solve; the OPENCV8 solve). Writes JSON with ``--json PATH``; the table is last.

    .venv/bin/python benchmarks/calibration.py --json calib.json [--sim] [--quick]
"""

from __future__ import annotations

import argparse
import json
import time
from typing import Any

import cv2
import mrcal
import numpy as np
from _timing import time_runs

from lightslab.calibration import (
    FILTERS,
    BoardDetection,
    BoardSpec,
    LensModel,
    build_keystone_map,
    calibrate_intrinsics,
    calibration_poses,
    exact_remap,
    true_corners,
)
from lightslab.lightfield import LightSlab, Quad, look_at

TEX = [[0, 0], [1, 0], [1, 1], [0, 1]]


def psnr(a: np.ndarray, b: np.ndarray) -> float:
    mse = float(np.mean((a.astype(np.float64) - b.astype(np.float64)) ** 2))
    return float(10 * np.log10(255.0**2 / max(mse, 1e-12)))


def timed_spread(fn: Any, repeat: int) -> tuple[float, float]:
    """Median ms of ``repeat`` calls after a warm-up, and their (max - min) / median."""
    t = time_runs(fn, repeat=repeat, warmup=1)
    return t.median_ms, t.spread


def timed(fn: Any, repeat: int) -> float:
    return timed_spread(fn, repeat)[0]


def bench_filters(repeat: int) -> dict[str, Any]:
    n = 256
    uv = Quad([[-500, 250, 0, 1], [500, 250, 0, 1], [500, -250, 0, 1], [-500, -250, 0, 1]], TEX)
    st = Quad(
        [[-125, 125, 500, 1], [125, 125, 500, 1], [125, -125, 500, 1], [-125, -125, 500, 1]], TEX
    )
    slab = LightSlab(uv, st, (16, 16), (n, n))
    lens = LensModel.pinhole(600.0, 600.0, 319.5, 239.5, 640, 480)
    rng = np.random.default_rng(0)
    # st texture, rows top-first: band-limited noise plus a softened checker (edges at
    # the st grid's resolution, so PSNR measures resampling, not unrecoverable detail)
    noise = cv2.GaussianBlur(rng.random((n, n, 3)) * 255, (0, 0), 1.5)
    yy, xx = np.mgrid[0:n, 0:n]
    checker = cv2.GaussianBlur((255.0 * (((xx // 16) + (yy // 16)) % 2)), (0, 0), 0.8)
    tex = np.clip(0.6 * noise + 0.4 * checker[..., None], 0, 255)
    tex = tex.astype(np.uint8)
    out: dict[str, Any] = {"cases": {}}
    for name, eye in (
        ("oblique 35 deg", [350.0, 0.0, 0.0]),
        ("far, 60 deg", [1300.0, -300.0, -250.0]),
        ("near, 40 deg (minified)", [190.0, 40.0, 270.0]),
    ):
        T = look_at(eye, [0.0, 0.0, 500.0], up=[0, 1, 0])
        # exact inverse render of the st texture (supersampled 4x4 per pixel, area-correct)
        s = 4
        off = (np.arange(s) + 0.5) / s - 0.5
        xs = (np.arange(640)[:, None] + off).ravel()
        ys = (np.arange(480)[:, None] + off).ravel()
        q = np.stack(np.meshgrid(xs, ys), -1)
        d = lens.unproject(q) @ T[:3, :3].T
        o = T[:3, 3]
        lam = (500.0 - o[2]) / d[..., 2]
        X = o + lam[..., None] * d
        st_coord = slab.st.xyzw_to_tex_h(np.concatenate([X, np.ones((*X.shape[:-1], 1))], -1))
        st_coord = st_coord[..., :2] / st_coord[..., 2:3]
        cr = slab.st_to_index(st_coord)
        img = exact_remap(tex, cr, "bilinear").astype(np.float64)
        img = img.reshape(480, s, 640, s, 3).mean(axis=(1, 3))
        img = np.clip(np.rint(img), 0, 255).astype(np.uint8)
        build_ms = timed(lambda T=T: build_keystone_map(slab, T, lens), max(3, repeat // 4))
        km = build_keystone_map(slab, T, lens)
        label = f"{name}: st cell {min(km.footprint_px):.2f}-{max(km.footprint_px):.2f} px"
        v = km.valid.copy()
        v[:2], v[-2:], v[:, :2], v[:, -2:] = False, False, False, False
        rows: dict[str, Any] = {}
        for f in FILTERS:
            r: dict[str, Any] = {}
            fast = km.apply(img, f, exact=False)
            r["ms_fast"], r["ms_fast_spread"] = timed_spread(
                lambda f=f, km=km, img=img: km.apply(img, f, exact=False), repeat)
            r["psnr_fast_db"] = psnr(fast[v], tex[v])
            if f != "area":
                ex = km.apply(img, f, exact=True)
                r["ms_exact"], r["ms_exact_spread"] = timed_spread(
                    lambda f=f, km=km, img=img: km.apply(img, f, exact=True), max(3, repeat // 3)
                )
                r["psnr_exact_db"] = psnr(ex[v], tex[v])
                r["psnr_fast_vs_exact_db"] = psnr(fast[v], ex[v])
            rows[f] = r
        base = rows["bilinear"]["ms_fast"]
        for r in rows.values():
            r["speed_ratio_vs_bilinear"] = base / r["ms_fast"]
        out["cases"][label] = {
            "build_ms": build_ms,
            "footprint_px": km.footprint_px,
            "filters": rows,
        }
    return out


def bench_sim(filters: tuple[str, ...] = FILTERS) -> dict[str, Any]:
    """Through the simulation: gantry + pan/tilt aimed at the object vs the ideal slab."""
    import os

    os.environ.setdefault("MUJOCO_GL", "egl")
    from lightslab.simulation import (
        CameraIntrinsics,
        RigConfig,
        SimRig,
        load_rig,
        render_slab_image,
        slab_for_rig,
    )

    base = load_rig("configs/rigs/sim.yaml")
    cfg = RigConfig(
        gantry=base.gantry, camera=CameraIntrinsics(width=640, height=640, fx=1000, fy=1000)
    )
    rig = SimRig("configs/scenes/default.yaml", cfg)
    slab = slab_for_rig(rig, uv_samples=(4, 4), st_samples=(256, 256))
    cam = rig.rig_camera()
    lens = LensModel.pinhole(cam.fx, cam.fy, cam.cx, cam.cy, cam.width, cam.height)
    res: dict[str, list[float]] = {f: [] for f in filters}
    ms: dict[str, list[float]] = {f: [] for f in filters}
    for iu, iv in ((0, 0), (3, 3), (1, 2), (3, 0)):
        X = slab.uv.tex_to_xyzw(slab.index_to_uv(np.array([iu, iv], float)))
        X = X[:3] / X[3]
        rig.set_joint_positions({"x": X[0], "y": X[2], "turntable": 0.0})  # mm
        rig.aim_at([0.0, 0.0, 0.0])
        img = rig.render()
        ideal = render_slab_image(rig, slab, iv, iu)
        km = build_keystone_map(slab, rig.camera_pose("mm"), lens)
        for f in filters:
            res[f].append(psnr(km.apply(img, f)[km.valid], ideal[km.valid]))
            ms[f].append(timed(lambda f=f, km=km, img=img: km.apply(img, f), 5))
    rig.close()
    return {
        f: {
            "psnr_db_mean": float(np.mean(res[f])),
            "psnr_db_min": float(np.min(res[f])),
            "ms": float(np.mean(ms[f])),
        }
        for f in filters
    }


SPEC = BoardSpec(squares=(10, 7), square_mm=20.0, marker_mm=14.0, px_per_mm=10.0)
TRUE = LensModel.opencv8(
    np.array([[450.0, 0, 319.3], [0, 452.0, 241.2], [0, 0, 1]]),
    [-0.25, 0.08, 0.001, -0.0005, -0.01, 0, 0, 0],
    640,
    480,
)


def synthetic_dets(n: int, noise_px: float, seed: int) -> list[BoardDetection]:
    rng = np.random.default_rng(seed)
    dets = []
    for i, T in enumerate(calibration_poses(SPEC, TRUE, n, 210.0, seed=seed)):
        q = true_corners(SPEC, TRUE, T) + rng.normal(0, noise_px, (6, 9, 2))
        ok = (q[..., 0] > 0) & (q[..., 0] < 639) & (q[..., 1] > 0) & (q[..., 1] < 479)
        g = np.concatenate([q, np.where(ok, 1.0, -1.0)[..., None]], -1)
        g[~ok, :2] = -1
        dets.append(BoardDetection(f"c{i}", g, (640, 480), 0))
    return dets


def hull_rms(dets: list[BoardDetection], q: np.ndarray, values: np.ndarray) -> float:
    pts = np.concatenate([d.grid[d.grid[..., 2] > 0][:, :2] for d in dets]).astype(np.float32)
    hull = cv2.convexHull(pts)
    inside = np.array(
        [cv2.pointPolygonTest(hull, (float(x), float(y)), False) >= 0 for x, y in q.reshape(-1, 2)]
    ).reshape(q.shape[:2])
    return float(np.sqrt(np.mean(values[inside] ** 2)))


def true_error(res: Any) -> np.ndarray:
    difflen, *_ = mrcal.projection_diff(
        [res.model, TRUE.to_cameramodel()],
        distance=500.0,
        gridn_width=res.grid_q.shape[1],
        use_uncertainties=False,
    )
    return np.asarray(difflen)


def bench_poses(counts: tuple[int, ...], noise_px: float, seeds: int = 3) -> dict[str, Any]:
    """Per pose count: mean solve time and rms (over ``seeds`` noise draws and pose sets)
    of the true projection error and of the reported uncertainty."""
    out: dict[str, Any] = {}
    for n in counts:
        times, err2, unc2, ferr = [], [], [], []
        for seed in range(seeds):
            dets = synthetic_dets(n, noise_px, seed=11 + seed)
            t0 = time.perf_counter()
            res = calibrate_intrinsics(
                dets, SPEC, "opencv8", distance_mm=500.0, cross_validate=False
            )
            times.append(time.perf_counter() - t0)
            err2.append(hull_rms(dets, res.grid_q, true_error(res)) ** 2)
            unc2.append(hull_rms(dets, res.grid_q, res.uncertainty_px) ** 2)
            ferr.append(float(np.abs(res.lens.fxy / TRUE.fxy - 1).max() * 100))
        out[str(n)] = {
            "solve_s": float(np.mean(times)),
            "true_error_px_rms": float(np.sqrt(np.mean(err2))),
            "uncertainty_px_rms": float(np.sqrt(np.mean(unc2))),
            "focal_error_pct": float(np.mean(ferr)),
            "draws": seeds,
            "solve_spread": float((max(times) - min(times)) / np.median(times)),
        }
    base = out[str(counts[0])]["solve_s"]
    for r in out.values():
        r["time_ratio_vs_first"] = r["solve_s"] / base
    return out


def bench_models(n: int, noise_px: float) -> dict[str, Any]:
    dets = synthetic_dets(n, noise_px, seed=12)
    out: dict[str, Any] = {}
    for model in ("opencv8", "splined"):
        t0 = time.perf_counter()
        res = calibrate_intrinsics(dets, SPEC, model, distance_mm=500.0, cross_validate=False)
        solve_s = time.perf_counter() - t0
        out[model] = {
            "lensmodel": res.lens.lensmodel,
            "solve_s": solve_s,
            "rms_px": res.rms_px,
            "true_error_px_rms": hull_rms(dets, res.grid_q, true_error(res)),
            "uncertainty_px_rms": hull_rms(dets, res.grid_q, res.uncertainty_px),
        }
    base = out["opencv8"]["solve_s"]
    for r in out.values():
        r["time_ratio_vs_opencv8"] = r["solve_s"] / base
    return out


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--json", help="write results here")
    ap.add_argument("--sim", action="store_true", help="also measure through lightslab.simulation")
    ap.add_argument("--quick", action="store_true", help="fewer repeats and poses")
    args = ap.parse_args()
    repeat = 5 if args.quick else 20
    counts = (10, 20, 50) if args.quick else (10, 20, 50, 100)
    noise = 0.1
    results: dict[str, Any] = {"filters": bench_filters(repeat)}
    if args.sim:
        results["sim"] = bench_sim()
    results["poses"] = bench_poses(counts, noise)
    results["models"] = bench_models(30, noise)
    results["noise_px"] = noise
    results["repeat"] = repeat
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(results, fh, indent=2)

    from rich.console import Console
    from rich.table import Table

    con = Console()
    for label, case in results["filters"]["cases"].items():
        t = Table(
            title=f"keystone 640x480 -> 256x256, {label} (map build {case['build_ms']:.1f} ms)"
        )
        for c in (
            "filter",
            "ms (cv2)",
            "x vs bilinear",
            "PSNR cv2 dB",
            "ms exact",
            "PSNR exact dB",
            "cv2 vs exact dB",
        ):
            t.add_column(c, justify="right")
        for f, r in case["filters"].items():
            t.add_row(
                f,
                f"{r['ms_fast']:.2f}",
                f"{r['speed_ratio_vs_bilinear']:.2f}",
                f"{r['psnr_fast_db']:.2f}",
                f"{r.get('ms_exact', float('nan')):.2f}",
                f"{r.get('psnr_exact_db', float('nan')):.2f}",
                f"{r.get('psnr_fast_vs_exact_db', float('nan')):.1f}",
            )
        con.print(t)
    if "sim" in results:
        t = Table(title="through the simulation: reprojected vs ideal sheared-perspective slab")
        for c in ("filter", "PSNR mean dB", "PSNR min dB", "ms"):
            t.add_column(c, justify="right")
        for f, r in results["sim"].items():
            t.add_row(f, f"{r['psnr_db_mean']:.2f}", f"{r['psnr_db_min']:.2f}", f"{r['ms']:.2f}")
        con.print(t)
    t = Table(title=f"board poses vs accuracy (OPENCV8, iid corner noise {noise} px)")
    for c in ("poses", "solve s", "x vs 10", "true error px", "uncertainty px", "focal err %"):
        t.add_column(c, justify="right")
    for n, r in results["poses"].items():
        t.add_row(
            n,
            f"{r['solve_s']:.2f}",
            f"{r['time_ratio_vs_first']:.2f}",
            f"{r['true_error_px_rms']:.4f}",
            f"{r['uncertainty_px_rms']:.4f}",
            f"{r['focal_error_pct']:.4f}",
        )
    con.print(t)
    t = Table(title="lens model: time vs error (30 poses)")
    for c in ("model", "solve s", "x vs opencv8", "rms px", "true error px", "uncertainty px"):
        t.add_column(c, justify="right")
    for m, r in results["models"].items():
        t.add_row(
            m,
            f"{r['solve_s']:.2f}",
            f"{r['time_ratio_vs_opencv8']:.2f}",
            f"{r['rms_px']:.4f}",
            f"{r['true_error_px_rms']:.4f}",
            f"{r['uncertainty_px_rms']:.4f}",
        )
    con.print(t)


if __name__ == "__main__":
    main()
