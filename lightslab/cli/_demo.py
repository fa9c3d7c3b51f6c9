"""`lightslab demo`: the main job end to end, printing where the outputs are.

1. A daemon on the simulated rig (wire-protocol twins behind the real drivers) runs
   ``configs/recipes/demo.yaml``: four orientations, pan/tilt aimed at the object, keystone
   reprojection into the store, journalled; its REST API is live while it scans.
2. The scanned slab is compared with the ideal slab of the same recipe (``sim
   render-slab``): PSNR per slab, printed.
3. The scan is exported in every format (Stanford, lightpack, nerfstudio, COLMAP).
4. The scan is compressed to ``.lfz``; views and an orbit are rendered from the ``.lfz``.
5. When the real datasets are found (``LIGHTSLAB_DATA`` or ``../shared/datasets``), Lego
   Knights is imported, rendered, refocused and compressed; otherwise one line says how
   to add them.
"""

from __future__ import annotations

import os
import shutil
import time
from collections.abc import Callable
from pathlib import Path
from typing import Annotated, Any

import httpx
import numpy as np
import typer
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

from lightslab.lightfield import open_lightfield
from lightslab.lightfield.formats import plan_import
from lightslab.viewer import orbit_cameras, render_camera, render_uv_view, write_image, write_video

from ._errors import user_errors
from ._usage import CliUsageError, check_output, staged_output

console = Console()
REPO = Path(__file__).resolve().parents[2]
DEMO_RECIPE = REPO / "configs" / "recipes" / "demo.yaml"
SIM_RIG = REPO / "configs" / "rigs" / "sim.yaml"
MIN_PSNR_DB = 32.0


def _datasets() -> Path:
    env = os.environ.get("LIGHTSLAB_DATA")
    return Path(env) if env else REPO.parent / "shared" / "datasets"


def register(app: typer.Typer) -> None:
    app.command("demo")(demo_cmd)


def _write(path: Path, writer: Callable[..., None], *args: Any) -> None:
    """``writer(path, *args)`` through a temporary name (nothing whole-looking on Ctrl-C)."""
    with staged_output(path) as tmp:
        writer(tmp, *args)


def _psnr(a: np.ndarray, b: np.ndarray) -> float:
    mse = float(np.mean((a.astype(np.float64) - b.astype(np.float64)) ** 2))
    return float(10.0 * np.log10(255.0**2 / max(mse, 1e-12)))


def _scan(out: Path, time_scale: float, written: list[Path]) -> Path:
    """Run demo.yaml through a daemon on the sim rig, driven over its REST API."""
    from lightslab.daemon import DaemonService, ServerThread, ensure_token

    state_dir = out / "daemon-state"
    store = out / "sim_scan.lf"
    for p in (state_dir, store):  # the demo's own outputs of an earlier run
        shutil.rmtree(p, ignore_errors=True)
    t0 = time.perf_counter()
    service = DaemonService(SIM_RIG, state_dir, time_scale=time_scale)
    service.start()
    token = ensure_token(state_dir)
    server = ServerThread(service, token, port=0)
    try:
        url = server.start()
        console.print(f"daemon on the simulated rig at {url} (state {state_dir}, time scale "
                      f"{time_scale:g}); `lightslab status --url {url} --watch` follows it")
        auth = {"Authorization": f"Bearer {token}"}
        with httpx.Client(base_url=url, timeout=10.0) as client:
            r = client.post("/scans", json={"recipe_path": str(DEMO_RECIPE), "out": str(store)},
                            headers=auth)
            if r.status_code != 201:
                raise RuntimeError(f"POST /scans: {r.status_code} {r.text}")
            scan = r.json()
            with Progress(TextColumn("[bold]scan[/] {task.fields[state]}"), BarColumn(),
                          MofNCompleteColumn(), TextColumn("ETA"), TimeRemainingColumn(),
                          console=console, transient=True) as bar:
                task = bar.add_task("scan", total=scan["images_total"], state="scanning")
                while True:
                    st = client.get("/status").json()
                    bar.update(task, completed=st["images_done"], state=st["state"])
                    if st["state"] not in ("scanning", "pausing", "completing", "suspended"):
                        break
                    time.sleep(0.2)
            rec = client.get(f"/scans/{scan['id']}").json()
    finally:
        server.stop()
        service.close()
    if rec["state"] != "done":
        raise RuntimeError(f"demo scan {rec['id']} ended {rec['state']}: {rec['last_error']}")
    console.print(f"scanned {rec['images_done']} images ({rec['id']}) -> {store} "
                  f"in {time.perf_counter() - t0:.1f} s")
    written += [store, store / "raw", state_dir / "journal.sqlite"]
    return store


def _compare_ideal(store: Path, written: list[Path]) -> Any:
    from lightslab.simulation import SimRig, load_recipe, recipe_slab_args, render_ideal_slab

    t0 = time.perf_counter()
    lf = open_lightfield(store)
    sim = SimRig(REPO / "configs" / "scenes" / "default.yaml", SIM_RIG)
    try:
        ideal = render_ideal_slab(sim, **recipe_slab_args(load_recipe(DEMO_RECIPE)))
    finally:
        sim.close()
    psnrs = [_psnr(a, b) for a, b in zip(lf.samples, ideal.samples, strict=True)]
    worst = min(psnrs)
    console.print("scanned vs ideal slab (sim render-slab, same recipe): "
                  + ", ".join(f"{p:.1f}" for p in psnrs) + f" dB per slab "
                  f"({time.perf_counter() - t0:.1f} s); "
                  + ("[green]ok[/]" if worst >= MIN_PSNR_DB else
                     f"[red]below {MIN_PSNR_DB:g} dB[/]"))
    if worst < MIN_PSNR_DB:
        raise RuntimeError(f"scanned slab only {worst:.1f} dB against the ideal slab")
    return lf


def _compress_and_view(lf: Any, out: Path, frames: int, written: list[Path]) -> None:
    from lightslab.compression import CompressionSettings, compress_lightfield, load_lfz

    t0 = time.perf_counter()
    lfz = out / "sim_scan.lfz"
    with staged_output(lfz) as tmp:
        res = compress_lightfield(lf, tmp, CompressionSettings(codebook=1024))
    console.print(f"compressed -> {lfz}: {res.ratio:.0f}:1, {res.psnr_db:.1f} dB, "
                  f"{time.perf_counter() - t0:.1f} s")
    source = load_lfz(lfz)
    cams = orbit_cameras(lf, frames, 256)
    # The first frame compiles the renderer on a fresh install (numba caches it after), so
    # it is timed apart: the per-frame figure is what flying through costs.
    t0 = time.perf_counter()
    imgs = [render_camera(source, cams[0], "uvst")]
    first_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    imgs += [render_camera(source, cam, "uvst") for cam in cams[1:]]
    ms = 1e3 * (time.perf_counter() - t0) / (len(cams) - 1) if len(cams) > 1 else 1e3 * first_s
    gif = out / "sim_orbit_from_lfz.gif"
    _write(gif, write_video, np.stack(imgs), 12.0)
    p = out / "sim_view_from_lfz.png"
    _write(p, write_image, imgs[0])
    nv, nu = lf.slabs[0].shape[:2]
    q = out / "sim_uv_between_samples_uvst_from_lfz.png"
    _write(q, write_image, render_uv_view(source, (nv - 1) / 2, (nu - 1) / 2, 0, "uvst"))
    console.print(f"rendered {frames} orbit frames from the .lfz at {ms:.1f} ms/frame "
                  f"(the first, compiling the renderer if it was not cached: {first_s:.1f} s)")
    written += [lfz, p, q, gif]


def _export(store: Path, lf: Any, out: Path, written: list[Path]) -> None:
    """The scan in every export format: its slabs (Stanford, lightpack) and its raw
    captures with the gantry's poses (nerfstudio, COLMAP)."""
    from lightslab.daemon import export_scan
    from lightslab.lightfield.formats import write_lightpack, write_stanford

    t0 = time.perf_counter()
    root = out / "sim_scan_export"
    shutil.rmtree(root, ignore_errors=True)  # the demo's own output of an earlier run
    paths = {"stanford (slab 0)": root / "stanford",
             "lightpack": write_lightpack(lf, root / "lightpack", progress=False)}
    write_stanford(lf, root / "stanford", slab=0, progress=False)
    for fmt in ("nerfstudio", "colmap"):
        export_scan(store, root / fmt, fmt)
        paths[fmt] = root / fmt
    console.print(f"exported the scan as {', '.join(paths)} in {time.perf_counter() - t0:.1f} s "
                  "(nerfstudio and COLMAP: the raw captures with the gantry's poses, object "
                  "frame, metres)")
    written += list(paths.values())


def _lego(out: Path, frames: int, written: list[Path]) -> None:
    from lightslab.compression import CompressionSettings, compress_lightfield, load_lfz

    src = _datasets() / "lego-knights-17x17"
    if not src.is_dir():
        console.print(f"real data: skipped ({src} not found; set LIGHTSLAB_DATA to a folder "
                      "holding lego-knights-17x17 to add Lego Knights)")
        return
    store = out / "lego.lf"
    t0 = time.perf_counter()
    plan_import("stanford", src).to_store(store, overwrite=True)
    lf = open_lightfield(store)
    console.print(f"imported {src} -> {store} in {time.perf_counter() - t0:.1f} s")
    for r, c in ((8.0, 8.0), (3.5, 12.25), (12.5, 4.75)):
        for mode in ("nearest", "uv", "uvst"):
            p = out / f"lego_uv_{r:g}_{c:g}_{mode}.png"
            _write(p, write_image, render_uv_view(lf, r, c, 0, mode))
            written.append(p)
    p = out / "lego_refocus_aperture5.png"
    _write(p, write_image, render_uv_view(lf, 8.0, 8.0, 0, "uvst", disparity=-1.0, aperture=5))
    written.append(p)
    t0 = time.perf_counter()
    lfz = out / "lego_predictive.lfz"
    with staged_output(lfz) as tmp:
        res = compress_lightfield(lf, tmp, CompressionSettings(
            mode="predictive", tile=(4, 4, 2, 2), codebook=256, ref_spacing=8, ref_quality=95,
            entropy="ppmd"))
    console.print(f"compressed Lego (predictive) -> {lfz}: {res.ratio:.0f}:1, "
                  f"{res.psnr_db:.1f} dB, {time.perf_counter() - t0:.1f} s")
    p = out / "lego_uv_3.5_12.25_uvst_from_predictive_lfz.png"
    _write(p, write_image, render_uv_view(load_lfz(lfz), 3.5, 12.25, 0, "uvst"))
    cams = orbit_cameras(lf, frames, 256)
    gif = out / "lego_orbit.gif"
    _write(gif, write_video, np.stack([render_camera(lf, cam, "uvst") for cam in cams]), 12.0)
    written += [store, lfz, p, gif]


def demo_cmd(
    out: Annotated[Path, typer.Option("--out", "-o", help="Output folder.")] = Path("out/demo"),
    frames: Annotated[int, typer.Option("--frames", min=1, help="Orbit frames.")] = 24,
    time_scale: Annotated[float, typer.Option(
        "--time-scale", help="Simulated-time speed-up of the sim rig's twins.")] = 20.0,
) -> None:
    """The main job: a daemon scans configs/recipes/demo.yaml on the simulated rig
    (through the drivers and the twins), the scan is checked against the ideal slab,
    compressed, and rendered from the .lfz; then Lego Knights when the datasets are found.

    Every file is written under a temporary name and renamed when complete.

    Example:
    lightslab demo --out out/demo --frames 36
    """
    with user_errors():
        check_output(out, folder=True)
        if not time_scale > 0:
            raise CliUsageError(f"--time-scale must be > 0, got {time_scale:g}")
        out = out.resolve()
        out.mkdir(parents=True, exist_ok=True)
        written: list[Path] = []
        store = _scan(out, time_scale, written)
        lf = _compare_ideal(store, written)
        _export(store, lf, out, written)
        _compress_and_view(lf, out, frames, written)
        _lego(out, frames, written)
        console.print("[bold]outputs:[/]")
        for p in written:
            console.print(f"  {p}")
        console.print(f"fly through the scan in a browser: lightslab view {out / 'sim_scan.lfz'}")
