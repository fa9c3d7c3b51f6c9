"""Sim scan benchmark: the acquisition daemon end to end on the simulated rig, against the
same poses driven through the bare drivers, and against ``estimate_duration()``.

Scans (each on a fresh ``DaemonService`` over the wire-protocol twins and the MuJoCo
scene, so every scan starts from home):

* ``demo.yaml`` at two time scales (``--time-scales``, default 10 and 50). What scales
  with ``1 / time_scale`` is motion and the other waits in the rig's clock; what does not
  is fixed per-image cost. Solving ``wall / N = fixed + sim / time_scale`` from the two
  gives both (printed above the tables, with the model's simulated time per image).
* another grid: 12 x 6 uv, 96 x 160 st, two orientations, a 0.1 s dwell, time scale 40,
  so ``estimate_duration`` is checked on more than one recipe.
* a lion-sized scan: ``lion.yaml`` (4 x 32 x 16 uv x 256 x 256 st = 2048 images, the
  paper's Table II) at ``--lion-time-scale`` (default 100); ``--lion-uv`` shrinks it.

Per scan: the wall time from ``start_scan`` until the daemon is ``done`` (gantry parked);
the per-image parts the daemon measured (``StepTimes``: move, settle and capture on the
step loop, the critical path; reprojection and store in the worker pool, overlapping the
next move); the **daemon overhead** = wall time per image minus the mean of
(move + settle + capture), i.e. everything on the critical path that is not a device
call: safety reads, boundary checks, the pool hand-off, the scan's start and park spread
over its images (it must stay under 20 ms); ``estimate_duration()`` against the measured
wall time; and the ETA that ``status()`` reports at 10/25/50/75 % of the images (its
``eta_source`` is "measured" once a few steps are committed) and the plan-based ETA
(``estimate_duration`` times the share of images left: what ``status()`` reports before
it has measurements), each against the time actually left.

Baselines, measured in the same run right after each daemon scan (the machine is shared):

* **bare** (the ratio column "vs bare" = daemon wall / bare wall): the same plan's poses
  through ``open_rig_with_twins`` + ``Rig.move_pose`` + dwell + ``Rig.capture``: same
  time scale, scene and dwell; no daemon, so no reprojection, store or journal.
* **engine** (``--engine-steps`` steps, default 200): the daemon's ``RigEngine.move`` +
  ``sim_sleep`` + ``capture`` without the pool. Its move and capture times minus the
  modelled motion and frame wait are the fitted ``StepCosts.move_overhead_s`` and
  ``capture_overhead_s``; the daemon's excess over it is the contention of the step
  loop with the pool for the one interpreter lock, printed beside the model's
  ``contention_s`` per image.

Dataset export (with the lion-sized scan; ``--no-export`` skips it):

* **export time**: ``export_scan`` of the lion scan's store (the last round's) to
  nerfstudio and to COLMAP, each against a plain ``shutil.copytree`` of the store's
  ``raw/`` measured right after it (ratio "vs copy" = export / copy).
* **reprojection error of the exported poses**: sim scans of self-lit coloured marker
  spheres at known object-frame points (3 x 3 uv, 2 orientations; ``--quick`` 2 x 2),
  with a pinhole lens and an OpenCV-distorted one, exported to both formats; in every
  exported image the detected marker centroids against the known points projected through
  the exported pose and intrinsics (nerfstudio's conventions; COLMAP through pycolmap's
  camera model): median and max px per format and lens.

``--repeat N`` runs N daemon/baseline rounds per scan and reports the median round.

Usage::

    .venv/bin/python benchmarks/scan.py [--json out/bench/scan.json] [--quick]
        [--lion-uv 32x16] [--lion-time-scale 100] [--time-scales 10,50] [--repeat 1]
        [--only LABEL] [--no-export]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import statistics
import sys
import tempfile
import time
from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import Any

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

import cv2  # noqa: E402
import numpy as np  # noqa: E402
import pycolmap  # noqa: E402
from rich.console import Console  # noqa: E402
from rich.table import Table  # noqa: E402

from lightslab.calibration import LensModel  # noqa: E402
from lightslab.daemon import (  # noqa: E402
    DATASET_FORMATS,
    DEFAULT_SIM_RIG,
    DaemonService,
    DaemonState,
    Plan,
    Recipe,
    RigEngine,
    ScanRequest,
    StepCosts,
    StepTimes,
    estimate_duration,
    export_scan,
    load_recipe,
    open_rig_with_twins,
    plan_for,
)
from lightslab.drivers import load_rig_devices  # noqa: E402
from lightslab.lightfield import F64  # noqa: E402

RECIPES = REPO / "configs" / "recipes"
ETA_FRACTIONS = (0.10, 0.25, 0.50, 0.75)
FINAL = (DaemonState.DONE, DaemonState.FAULTED, DaemonState.ABORTED, DaemonState.ESTOPPED)
#: no fixed costs: estimate_duration then gives only the modelled waits in the rig's clock
ZERO_COSTS = replace(StepCosts(), **{f.name: 0.0 for f in fields(StepCosts)
                                     if f.name not in ("keystone_cache", "cpu_cores")})


def _quiet_egl_teardown() -> None:
    """MuJoCo's EGL renderers can only be freed by the thread that rendered (the scan
    thread, gone by then); the garbage collector's attempt from another thread prints a
    traceback per closed daemon. The process frees them at exit: drop that one message."""
    default = sys.unraisablehook

    def hook(u: Any) -> None:
        if type(u.exc_value).__name__ == "EGLError" and "Renderer.__del__" in repr(u.object):
            return
        default(u)

    sys.unraisablehook = hook


@dataclass
class Scenario:
    label: str
    recipe: Recipe
    time_scale: float


def _uv(text: str) -> tuple[int, int]:
    try:
        nu, nv = (int(x) for x in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"want NUxNV (e.g. 32x16), got {text!r}") from None
    if nu < 1 or nv < 1:
        raise argparse.ArgumentTypeError(f"uv samples must be >= 1, got {text!r}")
    return nu, nv


def _scales(text: str) -> list[float]:
    try:
        out = [float(x) for x in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"want comma-separated numbers, got {text!r}") from None
    if not out or any(not x > 0 for x in out):
        raise argparse.ArgumentTypeError(f"time scales must be > 0, got {text!r}")
    return out


def scenarios(args: argparse.Namespace) -> list[Scenario]:
    demo = load_recipe(RECIPES / "demo.yaml")
    lion = load_recipe(RECIPES / "lion.yaml")
    out = [Scenario(f"demo @ {ts:g}x", demo, ts) for ts in args.time_scales]
    grid = demo.model_copy(update={
        "name": "grid", "uv_samples": (6, 3) if args.quick else (12, 6),
        "st_samples": (96, 160), "turntable_deg": [0.0, 180.0],
        "settle": demo.settle.model_copy(update={"dwell_s": 0.1})})
    out.append(Scenario(f"grid {grid.uv_samples[0]}x{grid.uv_samples[1]} @ 40x", grid, 40.0))
    nu, nv = args.lion_uv
    lion = lion.model_copy(update={"uv_samples": (nu, nv)})
    out.append(Scenario(f"lion {nu}x{nv} @ {args.lion_time_scale:g}x", lion,
                        args.lion_time_scale))
    return out


# -- one daemon scan -----------------------------------------------------------------------
def daemon_scan(sc: Scenario, rig: Path, work: Path, poll_s: float = 0.05) -> dict[str, Any]:
    """One scan on a fresh daemon: wall time, the StepTimes, ETA samples."""
    state = Path(tempfile.mkdtemp(prefix="state-", dir=work))
    svc = DaemonService(rig, state, time_scale=sc.time_scale)
    svc.start()
    try:
        if svc.state != DaemonState.READY:
            raise RuntimeError(f"daemon not ready: {svc.state.value} ({svc.last_error})")
        n = sc.recipe.n_images
        samples: list[dict[str, Any]] = []
        want = list(ETA_FRACTIONS)
        t0 = time.perf_counter()
        svc.start_scan(ScanRequest(recipe=sc.recipe.model_dump(mode="json"),
                                   out=str(state / "scan.lf")))
        while True:
            st = svc.status()
            now = time.perf_counter()
            if st.state in FINAL:
                break
            while want and st.images_done >= want[0] * n:
                samples.append({"fraction": want.pop(0), "images_done": st.images_done,
                                "t_s": now - t0, "eta_s": st.eta_s,
                                "eta_source": st.eta_source})
            time.sleep(poll_s)
        wall = now - t0
        if st.state != DaemonState.DONE:
            raise RuntimeError(f"{sc.label}: scan ended {st.state.value}: {svc.last_error}")
        timings = list(svc.timings)
    finally:
        svc.close()
    for s in samples:
        s["actual_left_s"] = wall - s["t_s"]
    return {"wall_s": wall, "timings": timings, "eta": samples, "store": state / "scan.lf"}


# -- the same poses without the daemon -------------------------------------------------
def bare_scan(sc: Scenario, rig: Path) -> dict[str, float]:
    """Rig.move_pose + dwell + Rig.capture for every step of the plan: no daemon."""
    devices = load_rig_devices(rig)
    _, plan = plan_for(sc.recipe, rig, devices)
    r = sc.recipe
    rig_obj, twins = open_rig_with_twins(rig, sc.time_scale, r.scene)
    try:
        rig_obj.home(timeout=60.0)
        cam = rig_obj.camera
        assert cam is not None
        cam.configure(exposure_s=r.camera.exposure_s, gain_db=r.camera.gain_db)
        move = capture = 0.0
        t0 = time.perf_counter()
        for step in plan.steps:
            t = time.perf_counter()
            rig_obj.move_pose(step.pose(), r.settle.timeout_s)
            t1 = time.perf_counter()
            if r.settle.dwell_s > 0:
                time.sleep(r.settle.dwell_s / sc.time_scale)
            t2 = time.perf_counter()
            rig_obj.capture(cam.now(), r.camera.timeout_s)
            move += t1 - t
            capture += time.perf_counter() - t2
        wall = time.perf_counter() - t0
    finally:
        rig_obj.close()
        twins.close()
    n = len(plan)
    return {"wall_s": wall, "move_ms": 1e3 * move / n, "capture_ms": 1e3 * capture / n}


def engine_steps(sc: Scenario, rig: Path, steps: int) -> dict[str, float]:
    """The daemon's engine calls (move, dwell, capture) for the first ``steps`` steps, no
    pool: the fitted move and capture overheads of StepCosts."""
    devices = load_rig_devices(rig)
    _, plan = plan_for(sc.recipe, rig, devices)
    sub = Plan(plan.steps[:steps], plan.slabs)
    r = sc.recipe
    eng = RigEngine(rig, time_scale=sc.time_scale, scene=r.scene)
    try:
        eng.home()
        eng.prepare(r.camera.exposure_s, r.camera.gain_db)
        eng.capture(eng.now(), r.camera.timeout_s)  # the renderer's start: not per step
        move = capture = 0.0
        for step in sub.steps:
            t = time.perf_counter()
            eng.move(step.pose(), r.settle.timeout_s)
            t1 = time.perf_counter()
            eng.sim_sleep(r.settle.dwell_s)
            t2 = time.perf_counter()
            eng.capture(eng.now(), r.camera.timeout_s)
            move += t1 - t
            capture += time.perf_counter() - t2
    finally:
        eng.close()
    n = len(sub)
    sim = estimate_duration(sub, r, devices, sc.time_scale, costs=ZERO_COSTS)
    return {"steps": n, "move_ms": 1e3 * move / n, "capture_ms": 1e3 * capture / n,
            "move_overhead_ms": 1e3 * (move - sim["move_s"]) / n,
            "capture_overhead_ms": 1e3 * (capture - sim["capture_s"]) / n}


# -- dataset export: time, and the exported poses against known scene points ---------------
def export_times(store: Path, work: Path) -> list[dict[str, Any]]:
    """``export_scan`` of the store to each format, each followed by its baseline: a plain
    ``shutil.copytree`` of the store's ``raw/`` (images and sidecars)."""
    rows = []
    for fmt in DATASET_FORMATS:
        t = time.perf_counter()
        res = export_scan(store, work / f"export-{fmt}", fmt)  # type: ignore[arg-type]
        export_s = time.perf_counter() - t
        t = time.perf_counter()
        shutil.copytree(store / "raw", work / f"copy-{fmt}")
        copy_s = time.perf_counter() - t
        for d in (work / f"export-{fmt}", work / f"copy-{fmt}"):
            shutil.rmtree(d)
        rows.append({"format": fmt, "images": res.n_images, "linked": res.n_linked,
                     "export_s": export_s, "images_per_s": res.n_images / export_s,
                     "copy_s": copy_s, "vs_copy": export_s / copy_s})
    return rows


#: self-lit marker spheres: colour (R, G, B on/off) -> centre in the object (turntable)
#: frame, mm; at least ~29 px apart in every view of marker_recipe (the export tests' scene)
MARKERS_MM: dict[tuple[int, int, int], tuple[float, float, float]] = {
    (1, 0, 0): (0.0, 0.0, 0.0), (0, 1, 0): (75.0, 40.0, -85.0), (0, 0, 1): (45.0, 45.0, 80.0),
    (1, 1, 1): (85.0, 65.0, 30.0), (1, 1, 0): (-5.0, -45.0, -65.0),
    (1, 0, 1): (-75.0, -70.0, -10.0)}
P_OBJ_M = np.array(list(MARKERS_MM.values())) * 1e-3
#: the distorted lens: OpenCV k1, k2, p1, p2 (k3..k6 zero) on the sim rig's fx, fy, cx, cy
MARKER_DIST = [-0.3, 0.1, 0.002, -0.002, 0.0, 0.0, 0.0, 0.0]


def marker_scan(d: Path, distorted: bool, nuv: int) -> Path:
    """A sim scan (nuv x nuv uv, two orientations) of the marker scene on black through a
    ``DaemonService``; the distorted one renders and records an OpenCV lens. Its store."""
    d.mkdir(parents=True)
    objs = [f"  - {{name: m{i}, kind: sphere, pos_mm: {list(p)}, size_mm: [5], "
            f"rgba: [{c[0]}, {c[1]}, {c[2]}, 1], emission: 1}}"
            for i, (c, p) in enumerate(MARKERS_MM.items())]
    effects = (f"effects:\n  - {{name: lens_distortion, model: opencv8, coeffs: {MARKER_DIST}, "
               "supersample: 2}" if distorted else "effects: []")
    (d / "markers.yaml").write_text(
        "name: markers\nbackground_rgb: [0, 0, 0]\nambient: 0.0\nheadlight: 0.0\n"
        "surround: true\nplatter_z_mm: null\nlights: []\nobjects:\n" + "\n".join(objs)
        + f"\n{effects}\n")
    (d / "recipe.yaml").write_text(
        f"name: markers\nuv_samples: [{nuv}, {nuv}]\nst_samples: [32, 32]\n"
        "turntable_deg: [0, 90]\nslab: {uv_x_mm: [-120, 120], uv_y_mm: [-80, 80], "
        "st_size_mm: [250, 250]}\naim: {policy: object_centre, target_mm: [0, 0, 0]}\n"
        "scene: markers.yaml\n")
    lens = None
    if distorted:
        K = np.array([[400.0, 0, 127.5], [0, 400.0, 127.5], [0, 0, 1]])
        lens = d / "lens.cameramodel"
        LensModel.opencv8(K, MARKER_DIST, 256, 256).to_cameramodel().write(str(lens))
    svc = DaemonService(DEFAULT_SIM_RIG, d / "state", time_scale=30.0, intrinsics_path=lens)
    svc.start()
    try:
        svc.start_scan(ScanRequest(recipe_path=str(d / "recipe.yaml"), out=str(d / "scan.lf")))
        while (st := svc.status()).state not in FINAL:
            time.sleep(0.02)
        if st.state != DaemonState.DONE:
            raise RuntimeError(f"marker scan {d}: ended {st.state.value}: {svc.last_error}")
    finally:
        svc.close()
    return d / "scan.lf"


def detect_markers(path: Path) -> F64:
    """(N, 2) marker centroids in ``path`` in MARKERS_MM order, pixel (0, 0) at the centre
    of the top-left pixel: threshold, connected components, colour code from each blob's
    mean colour, intensity-weighted centroid."""
    bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if bgr is None:
        raise RuntimeError(f"{path}: cannot read the exported image")
    rgb = bgr[:, :, ::-1]
    g = rgb.max(axis=2).astype(np.float64)
    n, labels = cv2.connectedComponents((g > 20).astype(np.uint8), connectivity=8)
    found: dict[tuple[int, ...], tuple[float, float]] = {}
    for i in range(1, n):
        ys, xs = np.nonzero(labels == i)
        mean = rgb[ys, xs].astype(np.float64).mean(axis=0)
        w = g[ys, xs]
        found[tuple(int(v) for v in mean / mean.max() > 0.5)] = (float(xs @ w / w.sum()),
                                                                 float(ys @ w / w.sum()))
    if set(found) != set(MARKERS_MM):
        raise RuntimeError(f"{path}: markers found {sorted(found)}, want {sorted(MARKERS_MM)}")
    return np.array([found[c] for c in MARKERS_MM])


def nerfstudio_px(meta: dict[str, Any], frame: dict[str, Any]) -> F64:
    """P_OBJ_M through nerfstudio's camera: ``transform_matrix`` camera-to-world with
    OpenGL axes (x right, y up, z back), OPENCV distortion, rays through pixel index + 0.5;
    returned with pixel (0, 0) at the centre of the top-left pixel."""
    T = np.asarray(frame["transform_matrix"], dtype=np.float64)
    p = (np.linalg.inv(T) @ np.c_[P_OBJ_M, np.ones(len(P_OBJ_M))].T)[:3]
    x, y = p[0] / -p[2], -p[1] / -p[2]
    k = {n: float(meta.get(n, 0.0)) for n in ("k1", "k2", "k3", "p1", "p2")}
    r2 = x * x + y * y
    radial = 1 + r2 * (k["k1"] + r2 * (k["k2"] + r2 * k["k3"]))
    xd = x * radial + 2 * k["p1"] * x * y + k["p2"] * (r2 + 2 * x * x)
    yd = y * radial + k["p1"] * (r2 + 2 * y * y) + 2 * k["p2"] * x * y
    return np.c_[meta["fl_x"] * xd + meta["cx"], meta["fl_y"] * yd + meta["cy"]] - 0.5


def reprojection_px(folder: Path, fmt: str) -> F64:
    """|detected - projected| (px) of every marker in every exported image."""
    if fmt == "nerfstudio":
        meta = json.loads((folder / "transforms.json").read_text())
        pairs = [(folder / f["file_path"], nerfstudio_px(meta, f)) for f in meta["frames"]]
    else:  # COLMAP's own camera model; its pixel (0.5, 0.5) is the top-left pixel's centre
        rec = pycolmap.Reconstruction(str(folder))
        pairs = [(folder / "images" / im.name,
                  np.array([np.asarray(im.project_point(p)).ravel() for p in P_OBJ_M]) - 0.5)
                 for im in rec.images.values()]
    return np.concatenate([np.linalg.norm(detect_markers(path) - uv, axis=1)
                           for path, uv in pairs])


def reprojection_rows(work: Path, nuv: int) -> list[dict[str, Any]]:
    rows = []
    for distorted in (False, True):
        lens = "opencv" if distorted else "pinhole"
        store = marker_scan(work / f"markers-{lens}", distorted, nuv)
        for fmt in DATASET_FORMATS:
            res = export_scan(store, work / f"markers-{lens}-{fmt}", fmt)  # type: ignore[arg-type]
            e = reprojection_px(res.out_dir, fmt)
            rows.append({"format": fmt, "lens": lens, "images": res.n_images,
                         "markers": int(e.size), "median_px": float(np.median(e)),
                         "max_px": float(e.max())})
    return rows


# -- summaries ---------------------------------------------------------------------------
PARTS = ("move_s", "settle_s", "capture_s", "reprojection_s", "store_s")


def parts_ms(timings: list[StepTimes]) -> dict[str, float]:
    return {p[:-2] + "_ms": 1e3 * statistics.fmean(getattr(t, p) for t in timings)
            for p in PARTS}


def trend(timings: list[StepTimes], bins: int = 5) -> list[dict[str, float]]:
    """Mean parts (ms) per fifth of the scan, in commit order: does anything grow?"""
    n = len(timings)
    return [parts_ms(timings[i * n // bins:(i + 1) * n // bins]) for i in range(bins)
            if (i + 1) * n // bins > i * n // bins]


def _median_index(values: list[float]) -> int:
    return sorted(range(len(values)), key=values.__getitem__)[(len(values) - 1) // 2]


def summarise(sc: Scenario, rounds: list[dict[str, Any]], rig: Path) -> dict[str, Any]:
    devices = load_rig_devices(rig)
    _, plan = plan_for(sc.recipe, rig, devices)
    est = estimate_duration(plan, sc.recipe, devices, sc.time_scale)
    sim = estimate_duration(plan, sc.recipe, devices, sc.time_scale, costs=ZERO_COSTS)
    rnd = rounds[_median_index([r["daemon"]["wall_s"] for r in rounds])]
    run, bare, engine = rnd["daemon"], rnd["bare"], rnd["engine"]
    n = len(plan)
    wall = run["wall_s"]
    parts = parts_ms(run["timings"])
    critical = parts["move_ms"] + parts["settle_ms"] + parts["capture_ms"]
    per_image = 1e3 * wall / n
    eta = []
    for s in run["eta"]:
        plan_eta = est["total_s"] * (n - s["images_done"]) / n
        left = s["actual_left_s"]
        eta.append({**s, "plan_eta_s": plan_eta, "plan_err_pct": 100.0 * (plan_eta - left) / left,
                    "measured_err_pct": None if s["eta_s"] is None
                    else 100.0 * (s["eta_s"] - left) / left})
    c = StepCosts()
    fit: dict[str, float | None] = {
        "step_overhead_ms": per_image - critical
        - 1e3 * (est["start_s"] + est["finish_s"] + est["park_s"]) / n,
        "reprojection_ms": parts["reprojection_ms"], "store_ms": parts["store_ms"],
        "move_overhead_ms": None, "capture_overhead_ms": None, "contention_ms": None,
        "model_contention_ms": 1e3 * est["contention_s"] / n}
    if engine is not None:
        daemon_ovh = (parts["move_ms"] + parts["capture_ms"]
                      - 1e3 * (sim["move_s"] + sim["capture_s"] + c.first_capture_s) / n)
        fit.update(move_overhead_ms=engine["move_overhead_ms"],
                   capture_overhead_ms=engine["capture_overhead_ms"],
                   contention_ms=daemon_ovh - engine["move_overhead_ms"]
                   - engine["capture_overhead_ms"])
    return {
        "label": sc.label, "recipe": sc.recipe.name, "images": n,
        "uv": list(sc.recipe.uv_samples), "st": list(sc.recipe.st_samples),
        "orientations": len(sc.recipe.turntable_deg), "time_scale": sc.time_scale,
        "wall_s": wall, "walls_s": [r["daemon"]["wall_s"] for r in rounds],
        "per_image_ms": per_image, **parts, "critical_ms": critical,
        "overhead_ms": per_image - critical,
        "bare": bare, "bare_walls_s": [r["bare"]["wall_s"] for r in rounds if r["bare"]],
        "vs_bare": wall / bare["wall_s"] if bare else None,
        "excess_vs_bare_ms": 1e3 * (wall - bare["wall_s"]) / n if bare else None,
        "engine": engine,
        "estimate": est, "estimate_err_pct": 100.0 * (est["total_s"] - wall) / wall,
        # Against each round too: the scans that are CPU-bound vary from run to run.
        "estimate_err_range_pct": [100.0 * (est["total_s"] - w) / w for w in
                                   (max(r["daemon"]["wall_s"] for r in rounds),
                                    min(r["daemon"]["wall_s"] for r in rounds))],
        "model_sim_ms_per_image": 1e3 * sc.time_scale
        * (sim["move_s"] + sim["settle_s"] + sim["capture_s"]) / n,
        "eta": eta, "fit": fit, "trend": trend(run["timings"]),
        "load_avg": rnd["load_avg"],
    }


def split_fixed(rows: list[dict[str, Any]]) -> dict[str, Any] | None:
    """From demo.yaml at two time scales: per image, wall = fixed + sim / time_scale."""
    demo = [r for r in rows if r["recipe"] == "demo"]
    if len(demo) < 2 or demo[0]["time_scale"] == demo[-1]["time_scale"]:
        return None
    a, b = demo[0], demo[-1]
    wa, wb = a["wall_s"] / a["images"], b["wall_s"] / b["images"]
    sim = (wa - wb) / (1 / a["time_scale"] - 1 / b["time_scale"])
    return {"sim_ms_per_image": 1e3 * sim,
            "fixed_ms_per_image": 1e3 * (wa - sim / a["time_scale"]),
            "model_sim_ms_per_image": a["model_sim_ms_per_image"],
            "time_scales": [a["time_scale"], b["time_scale"]]}


def machine() -> dict[str, Any]:
    return {"platform": platform.platform(), "python": platform.python_version(),
            "cpus": os.cpu_count(), "processor": platform.processor() or platform.machine(),
            "load_avg_start": list(os.getloadavg())}


def _fmt(v: float | None, spec: str = ".1f") -> str:
    return "-" if v is None else format(v, spec)


def main(argv: list[str] | None = None) -> dict[str, Any]:
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--json", type=Path, help="write the results here")
    ap.add_argument("--quick", action="store_true",
                    help="short run: lion-sized scan shrunk to 8x4 uv, a 6x3 grid")
    ap.add_argument("--lion-uv", type=_uv, default=None,
                    help="uv samples NUxNV of the lion-sized scan (default 32x16; --quick 8x4)")
    ap.add_argument("--lion-time-scale", type=float, default=100.0)
    ap.add_argument("--time-scales", type=_scales, default=[10.0, 50.0],
                    help="demo.yaml time scales, comma-separated (default 10,50)")
    ap.add_argument("--repeat", type=int, default=1, help="rounds per scan (median reported)")
    ap.add_argument("--engine-steps", type=int, default=200,
                    help="steps of the engine-only baseline (0: skip)")
    ap.add_argument("--no-bare", action="store_true", help="skip the bare-driver baseline")
    ap.add_argument("--only", default="", help="run only the scans whose label contains this")
    ap.add_argument("--no-export", action="store_true",
                    help="skip the export timing and the exported poses' reprojection error")
    args = ap.parse_args(argv)
    if args.lion_uv is None:
        args.lion_uv = (8, 4) if args.quick else (32, 16)
    _quiet_egl_teardown()
    console = Console(width=170)
    rig = DEFAULT_SIM_RIG
    info = machine()
    rows = []
    export: dict[str, Any] | None = None
    with tempfile.TemporaryDirectory(prefix="lightslab-scan-bench-") as tmp:
        for sc in scenarios(args):
            if args.only and args.only not in sc.label:
                continue
            rounds = []
            for k in range(max(1, args.repeat)):
                load = os.getloadavg()[0]
                console.print(f"[{k + 1}/{args.repeat}] {sc.label}: {sc.recipe.n_images} images "
                              f"(load {load:.1f}): daemon ...")
                rnd: dict[str, Any] = {"daemon": daemon_scan(sc, rig, Path(tmp)),
                                       "bare": None, "engine": None}
                console.print(f"  daemon {rnd['daemon']['wall_s']:.1f} s")
                if not args.no_bare:
                    rnd["bare"] = bare_scan(sc, rig)
                    console.print(f"  bare drivers {rnd['bare']['wall_s']:.1f} s")
                if args.engine_steps > 0:
                    rnd["engine"] = engine_steps(sc, rig, args.engine_steps)
                rnd["load_avg"] = [load, os.getloadavg()[0]]
                rounds.append(rnd)
            row = summarise(sc, rounds, rig)
            rows.append(row)
            console.print(f"  estimate {row['estimate']['total_s']:.1f} s "
                          f"({row['estimate_err_pct']:+.1f} %), daemon overhead "
                          f"{row['overhead_ms']:.1f} ms/image")
            if sc.recipe.name == "lion" and not args.no_export:
                console.print(f"  export {rounds[-1]['daemon']['store'].name} ...")
                export = {"scan": sc.label,
                          "timing": export_times(rounds[-1]["daemon"]["store"], Path(tmp))}
                nuv = 2 if args.quick else 3
                console.print(f"  marker scans ({nuv}x{nuv} uv, 2 orientations, pinhole and "
                              "opencv lens), export, reprojection ...")
                export["reprojection"] = reprojection_rows(Path(tmp), nuv)
    info["load_avg_end"] = list(os.getloadavg())
    result = {"rows": rows, "fixed_vs_motion": split_fixed(rows), "machine": info,
              "repeat": args.repeat, "step_costs": StepCosts().__dict__, "export": export,
              "overhead_definition": (
                  "wall per image minus mean(move + settle + capture) of the daemon's "
                  "StepTimes; reprojection and store run in the worker pool, off the "
                  "critical path")}
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(result, indent=1))

    split = result["fixed_vs_motion"]
    if split is not None:
        console.print(f"demo at {split['time_scales'][0]:g}x and {split['time_scales'][1]:g}x: "
                      f"fixed {split['fixed_ms_per_image']:.1f} ms/image; motion, dwell and "
                      f"frame waits {split['sim_ms_per_image']:.0f} ms/image in the rig's "
                      f"clock (model: {split['model_sim_ms_per_image']:.0f})")
    costs = StepCosts()
    fit = Table(title="StepCosts fitted per scan, ms (defaults: move "
                      f"{costs.move_overhead_s * 1e3:g}, capture "
                      f"{costs.capture_overhead_s * 1e3:g}, step "
                      f"{costs.step_overhead_s * 1e3:g}; contention = the daemon's excess "
                      "over the engine alone, and the model's)")
    for col in ("scan", "move overhead", "capture overhead", "step overhead",
                "contention", "model", "reprojection", "store"):
        fit.add_column(col, justify="left" if col == "scan" else "right")
    for r in rows:
        f = r["fit"]
        fit.add_row(r["label"], *(_fmt(f[k]) for k in (
            "move_overhead_ms", "capture_overhead_ms", "step_overhead_ms", "contention_ms",
            "model_contention_ms", "reprojection_ms", "store_ms")))
    console.print(fit)
    eta = Table(title="ETA error against the time actually left: status() (measured) / "
                      "plan-based")
    eta.add_column("scan")
    for frac in ETA_FRACTIONS:
        eta.add_column(f"at {frac:.0%}", justify="right")
    for r in rows:
        cells = {s["fraction"]: f"{_fmt(s['measured_err_pct'], '+.0f')} / "
                                f"{s['plan_err_pct']:+.0f} %" for s in r["eta"]}
        eta.add_row(r["label"], *(cells.get(frac, "-") for frac in ETA_FRACTIONS))
    console.print(eta)
    if export is not None:
        ex = Table(title=f"dataset export of {export['scan']} (vs copy = export / shutil.copytree "
                         "of the store's raw/, measured right after; images hard-linked)")
        for col in ("format", "images", "linked", "export s", "images/s", "copy s", "vs copy"):
            ex.add_column(col, justify="left" if col == "format" else "right")
        for e in export["timing"]:
            ex.add_row(e["format"], str(e["images"]), str(e["linked"]), f"{e['export_s']:.3f}",
                       f"{e['images_per_s']:.0f}", f"{e['copy_s']:.3f}", f"{e['vs_copy']:.2f}x")
        console.print(ex)
        rp = Table(title="exported poses: known marker centres projected through each "
                         "format's pose and intrinsics against where the sim drew them, px")
        for col in ("format", "lens", "images", "markers", "median px", "max px"):
            rp.add_column(col, justify="left" if col in ("format", "lens") else "right")
        for e in export["reprojection"]:
            rp.add_row(e["format"], e["lens"], str(e["images"]), str(e["markers"]),
                       f"{e['median_px']:.3f}", f"{e['max_px']:.3f}")
        console.print(rp)
    t = Table(title=f"sim scans through the daemon ({info['cpus']} CPUs, load "
                    f"{info['load_avg_start'][0]:.1f}-{info['load_avg_end'][0]:.1f}, median "
                    f"of {args.repeat}; parts in ms per image; vs bare = daemon / bare drivers, excess = "
                    "their difference per image)")
    for col in ("scan", "images", "wall s", "bare s", "vs bare", "excess", "move", "settle",
                "capture", "reproj", "store", "overhead", "estimate s", "est err",
                "per round"):
        t.add_column(col, justify="left" if col == "scan" else "right")
    for r in rows:
        t.add_row(r["label"], str(r["images"]), f"{r['wall_s']:.1f}",
                  _fmt(r["bare"]["wall_s"] if r["bare"] else None),
                  _fmt(r["vs_bare"], ".2f") + ("x" if r["vs_bare"] else ""),
                  _fmt(r["excess_vs_bare_ms"]),
                  f"{r['move_ms']:.1f}", f"{r['settle_ms']:.1f}", f"{r['capture_ms']:.1f}",
                  f"{r['reprojection_ms']:.1f}", f"{r['store_ms']:.1f}",
                  f"{r['overhead_ms']:.1f}", f"{r['estimate']['total_s']:.1f}",
                  f"{r['estimate_err_pct']:+.1f} %",
                  "{:+.1f}..{:+.1f} %".format(*r["estimate_err_range_pct"]))
    console.print(t)
    return result


if __name__ == "__main__":
    main()
