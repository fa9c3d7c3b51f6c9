"""Scan knobs for the accuracy-against-time report: the uv grid density of a sim scan, and
the settle tolerance with the ``servo_dynamics`` effect on.

Every scan runs end to end through a fresh ``DaemonService`` over the wire-protocol twins
and the MuJoCo scene (one orientation of the default scene, st 96 x 96). Per scan:

* **scan time**: wall time from ``start_scan`` until the daemon is ``done``, at
  ``--time-scale`` (the rig's clock runs that much faster than the wall clock);
* **novel-view PSNR**: a camera off every uv grid (on the uv plane, looking at the object),
  rendered by the viewer (uvst) from the scanned store, against the simulation's ideal
  pinhole render of the same camera, over the pixels the slab covers;
* **pointing error**: from the raw sidecars, the largest distance between the commanded and
  the read-back carriage position (mm) and pan/tilt angle (degrees) over the scan's images.

Baselines (the same run): the sparsest grid for the density sweep; the kinematic rig (no
servo dynamics, the rig file's tolerance) for the tolerance sweep. The tolerance is
checked on top of each axis's own in-position flag, so it can only lengthen a move: the
sweep is of x/y tolerances (pan/tilt keep the rig file's) mostly tighter than the rig's.
With ``--repeat N`` each scan runs N times; the median time and the spread over runs
(max - min) / median are reported. A scan that faults is retried once and its fault kept.

    .venv/bin/python benchmarks/report_scan.py [--json out/bench/report_scan.json] [--quick]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

import numpy as np  # noqa: E402
from rich.console import Console  # noqa: E402
from rich.table import Table  # noqa: E402

from lightslab.daemon import (  # noqa: E402
    DEFAULT_SIM_RIG,
    DaemonService,
    DaemonState,
    ScanRequest,
)
from lightslab.lightfield import PinholeCamera, camera_uvst, look_at, open_lightfield  # noqa: E402
from lightslab.simulation import SimRig, SlabPlacement, load_scene  # noqa: E402
from lightslab.simulation import render_ground_truth_view as truth_view  # noqa: E402
from lightslab.viewer import render_camera  # noqa: E402

SCENE = REPO / "configs" / "scenes" / "default.yaml"
FINAL = (DaemonState.DONE, DaemonState.FAULTED, DaemonState.ABORTED, DaemonState.ESTOPPED)
UV_X_MM, UV_Y_MM, ST_MM = (-160.0, 160.0), (-120.0, 120.0), (250.0, 250.0)
ST_N = 96


def novel_camera() -> PinholeCamera:
    """Off the uv grid of every density swept (3, 5, 9, 17 per axis), on the uv plane."""
    eye = np.array([37.0, -500.0, 23.0])
    return PinholeCamera(170.0, 170.0, 39.5, 39.5, 80, 80,
                         look_at(eye, [0.0, 0.0, 0.0], up=[0.0, 0.0, 1.0]))


def write_inputs(d: Path, nuv: int, tolerance_mm: float | None, dynamics: bool) -> Path:
    """A scene (the default one, with ``servo_dynamics`` when asked) and a recipe."""
    d.mkdir(parents=True, exist_ok=True)
    scene = load_scene(SCENE)
    if dynamics:
        from lightslab.simulation import EffectConfig

        scene = scene.model_copy(update={"effects": [EffectConfig(name="servo_dynamics")]})
    (d / "scene.json").write_text(scene.model_dump_json())
    settle = "{dwell_s: 0.0, timeout_s: 60"
    if tolerance_mm is not None:
        # x/y only: pan/tilt keep the rig file's tolerance, which is already near the
        # servos' one-tick resolution (a tighter one could never be met)
        settle += f", tolerance_mm: {tolerance_mm:g}"
    (d / "recipe.yaml").write_text(
        f"name: sweep\nuv_samples: [{nuv}, {nuv}]\nst_samples: [{ST_N}, {ST_N}]\n"
        f"turntable_deg: [0]\nslab: {{uv_x_mm: {list(UV_X_MM)}, uv_y_mm: {list(UV_Y_MM)}, "
        f"st_size_mm: {list(ST_MM)}}}\naim: {{policy: object_centre, target_mm: [0, 0, 0]}}\n"
        f"settle: {settle}}}\nreprojection: {{filter: area, workers: 2}}\n"
        f"scene: {d / 'scene.json'}\n")
    return d / "recipe.yaml"


def daemon_scan(recipe: Path, state: Path, time_scale: float) -> tuple[float, Path]:
    svc = DaemonService(DEFAULT_SIM_RIG, state, time_scale=time_scale)
    svc.start()
    try:
        if svc.state != DaemonState.READY:
            raise RuntimeError(f"daemon not ready: {svc.state.value} ({svc.last_error})")
        t0 = time.perf_counter()
        svc.start_scan(ScanRequest(recipe_path=str(recipe), out=str(state / "scan.lf")))
        while (st := svc.status()).state not in FINAL:
            time.sleep(0.02)
        wall = time.perf_counter() - t0
        if st.state != DaemonState.DONE:
            raise RuntimeError(f"scan ended {st.state.value}: {svc.last_error}")
    finally:
        svc.close()
    return wall, state / "scan.lf"


def pointing_error(store: Path) -> dict[str, float]:
    lin, ang = [], []
    for p in sorted((store / "raw").glob("*.json")):
        s = json.loads(p.read_text())
        c, r = s["joints_commanded"], s["joints_read_back"]
        lin.append(max(abs(c[j] - r[j]) for j in ("x", "y") if j in c))  # mm
        ang.append(float(np.degrees(max(abs(c[j] - r[j]) for j in ("pan", "tilt") if j in c))))
    return {"pointing_mm_max": max(lin), "pointing_deg_max": max(ang),
            "pointing_mm_median": statistics.median(lin)}


def novel_psnr(store: Path, truth: np.ndarray) -> float:
    lf = open_lightfield(store)
    cam = novel_camera()
    _, valid = camera_uvst(cam, lf.slabs[0])
    img = render_camera(lf, cam, mode="uvst")
    d = (img.astype(np.float64) - truth.astype(np.float64))[valid]
    return float(10 * np.log10(255.0**2 / max(float(np.mean(d**2)), 1e-12)))


def one(work: Path, label: str, nuv: int, tol: float | None, dynamics: bool,
        time_scale: float, repeat: int, truth: np.ndarray, console: Console) -> dict[str, Any]:
    walls, psnrs, points, faults = [], [], [], []
    for k in range(repeat + 1):  # one spare run: a scan that faults is retried once
        if len(walls) == repeat or len(faults) > 1:
            break
        d = work / f"{label.replace(' ', '_')}-{k}"
        recipe = write_inputs(d, nuv, tol, dynamics)
        try:
            wall, store = daemon_scan(recipe, d / "state", time_scale)
        except RuntimeError as exc:  # kept in the results: a fault is a finding
            faults.append(str(exc))
            console.print(f"  [red]{label}: {exc}")
            continue
        walls.append(wall)
        psnrs.append(novel_psnr(store, truth))
        points.append(pointing_error(store))
    row: dict[str, Any] = {"label": label, "uv": nuv, "images": nuv * nuv,
                           "tolerance_mm": tol, "servo_dynamics": dynamics,
                           "time_scale": time_scale, "faults": faults, "runs": len(walls)}
    if not walls:
        return {**row, "scan_s": None, "psnr_db": None, "spread": None}
    med = statistics.median(walls)
    row.update({"scan_s": med, "scan_s_runs": walls,
                "spread": (max(walls) - min(walls)) / med if len(walls) > 1 else None,
                "psnr_db": statistics.median(psnrs),
                **{k: max(p[k] for p in points) for k in points[0]}})
    console.print(f"  {label}: {med:.1f} s, {row['psnr_db']:.2f} dB, pointing "
                  f"{row['pointing_mm_max']:.3f} mm / {row['pointing_deg_max']:.4f} deg")
    return row


def main(argv: list[str] | None = None) -> dict[str, Any]:
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--json", type=Path, help="write the results here")
    ap.add_argument("--quick", action="store_true", help="fewer densities and tolerances")
    ap.add_argument("--time-scale", type=float, default=40.0)
    ap.add_argument("--repeat", type=int, help="scans per setting (default 3, quick 2)")
    args = ap.parse_args(argv)
    repeat = args.repeat or (2 if args.quick else 3)
    console = Console(width=150)
    densities = (3, 5, 9) if args.quick else (3, 5, 9, 17)
    # The tolerance is checked on top of the axes' own in-position flag, so one looser than
    # the rig file's (0.1 mm) cannot end a move sooner: the sweep goes mostly tighter.
    tolerances: tuple[float | None, ...] = ((None, 0.02, 1.0) if args.quick
                                            else (None, 0.01, 0.03, 1.0))
    nuv_tol = 3 if args.quick else 5
    scene = load_scene(SCENE).model_copy(update={"slab": SlabPlacement(
        uv_x_mm=UV_X_MM, uv_y_mm=UV_Y_MM, st_size_mm=ST_MM)})
    rig = SimRig(scene, max_frame_px=256)
    truth = truth_view(rig, novel_camera())
    rig.close()
    t_start = time.perf_counter()
    uv_rows, tol_rows = [], []
    with tempfile.TemporaryDirectory(prefix="lightslab-report-scan-") as tmp:
        work = Path(tmp)
        console.print("uv grid density (kinematic rig, default tolerance)")
        for n in densities:
            uv_rows.append(one(work, f"uv {n}x{n}", n, None, False, args.time_scale, repeat,
                               truth, console))
        console.print(f"settle tolerance with servo_dynamics ({nuv_tol}x{nuv_tol} uv)")
        tol_rows.append(one(work, "kinematic, rig tolerance", nuv_tol, None, False,
                            args.time_scale, repeat, truth, console))
        for tol in tolerances:
            name = "servo, rig tolerance" if tol is None else f"servo, {tol:g} mm"
            tol_rows.append(one(work, name, nuv_tol, tol, True, args.time_scale, repeat,
                                truth, console))
    result = {"uv_density": uv_rows, "settle_tolerance": tol_rows,
              "novel_camera": {"eye_mm": [37.0, -500.0, 23.0], "size": [80, 80]},
              "st": [ST_N, ST_N], "time_scale": args.time_scale, "repeat": repeat,
              "wall_s": time.perf_counter() - t_start, "cpus": os.cpu_count()}
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(result, indent=1))
    for title, rows, base in (("uv grid density", uv_rows, uv_rows[0]),
                              ("settle tolerance, servo dynamics", tol_rows, tol_rows[0])):
        t = Table(title=f"{title} (time scale {args.time_scale:g}, median of {repeat}; "
                        f"x baseline = scan time / {base['label']})")
        for col in ("setting", "images", "scan s", "x baseline", "novel-view PSNR dB",
                    "pointing mm", "pointing deg"):
            t.add_column(col, justify="left" if col == "setting" else "right")
        for r in rows:
            if r["scan_s"] is None or base["scan_s"] is None:
                t.add_row(r["label"], str(r["images"]), "faulted", "-", "-", "-", "-")
                continue
            t.add_row(r["label"], str(r["images"]), f"{r['scan_s']:.1f}",
                      f"{r['scan_s'] / base['scan_s']:.2f}", f"{r['psnr_db']:.2f}",
                      f"{r['pointing_mm_max']:.3f}", f"{r['pointing_deg_max']:.4f}")
        console.print(t)
    return result


if __name__ == "__main__":
    main()
