"""`lightslab demo`: the main job end to end on built-in data, printing where outputs are."""

from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.console import Console

from lightslab.lightfield import open_lightfield
from lightslab.lightfield.formats import plan_import
from lightslab.viewer import orbit_cameras, render_camera, render_uv_view, write_image, write_video

from ._errors import user_errors

console = Console()


def _datasets() -> Path:
    env = os.environ.get("LIGHTSLAB_DATA")
    return Path(env) if env else Path(__file__).resolve().parents[3] / "shared" / "datasets"


def register(app: typer.Typer) -> None:
    app.command("demo")(demo_cmd)


REPO = Path(__file__).resolve().parents[2]


def _simulated_scan(out: Path, frames: int, written: list[Path]) -> None:
    """The simulated rig: four turntable orientations of the default scene as ideal slabs
    (the scan), compressed to .lfz, then views and an orbit rendered from the .lfz."""
    import numpy as np

    from lightslab.compression import CompressionSettings, compress_lightfield, load_lfz
    from lightslab.simulation import SimRig, render_ideal_slab

    t0 = time.perf_counter()
    rig = SimRig(REPO / "configs" / "scenes" / "default.yaml")
    store = out / "sim_scan.lf"
    lf = render_ideal_slab(rig, (8, 8), (128, 128), turntable_deg=(0.0, 90.0, 180.0, 270.0),
                           out=store, progress=True, overwrite=True)
    console.print(f"simulated scan: 4 orientations x 8x8 views x 128^2 -> {store} "
                  f"in {time.perf_counter() - t0:.1f} s")
    t0 = time.perf_counter()
    lfz = out / "sim_scan.lfz"
    res = compress_lightfield(lf, lfz, CompressionSettings(codebook=1024))
    console.print(f"compressed -> {lfz}: {res.ratio:.0f}:1, {res.psnr_db:.1f} dB, "
                  f"{time.perf_counter() - t0:.1f} s")
    source = load_lfz(lfz)
    cams = orbit_cameras(lf, frames, 256)
    imgs = [render_camera(source, cam, "uvst") for cam in cams]
    gif = out / "sim_orbit_from_lfz.gif"
    write_video(gif, np.stack(imgs), 12.0)
    p = out / "sim_view_from_lfz.png"
    write_image(p, imgs[0])
    written += [store, lfz, p, gif]


def _lego_predictive(lf: Any, out: Path, written: list[Path]) -> None:
    """Dense views predict each other: predictive VQ at over 100:1, and a view from it."""
    from lightslab.compression import CompressionSettings, compress_lightfield, load_lfz

    t0 = time.perf_counter()
    lfz = out / "lego_predictive.lfz"
    res = compress_lightfield(lf, lfz, CompressionSettings(
        mode="predictive", tile=(4, 4, 2, 2), codebook=256, ref_spacing=8, ref_quality=95,
        entropy="ppmd"))
    console.print(f"compressed Lego (predictive) -> {lfz}: {res.ratio:.0f}:1, "
                  f"{res.psnr_db:.1f} dB, {time.perf_counter() - t0:.1f} s")
    p = out / "lego_uv_3.5_12.25_uvst_from_predictive_lfz.png"
    write_image(p, render_uv_view(load_lfz(lfz), 3.5, 12.25, 0, "uvst"))
    written += [lfz, p]


def demo_cmd(
    out: Annotated[Path, typer.Option("--out", "-o", help="output folder")] = Path("out/demo"),
    frames: Annotated[int, typer.Option("--frames", help="orbit frames")] = 24,
) -> None:
    """The main job on built-in data: a simulated scan of the default scene (four
    orientations), compressed, rendered from the .lfz; then Lego Knights
    (../shared/datasets) imported, novel views, refocus and an orbit."""
    with user_errors():
        out.mkdir(parents=True, exist_ok=True)
        written: list[Path] = []
        _simulated_scan(out, frames, written)
        src = _datasets() / "lego-knights-17x17"
        if not src.is_dir():
            raise FileNotFoundError(f"{src}: Lego Knights dataset not found (set LIGHTSLAB_DATA)")
        store = out / "lego.lf"
        t0 = time.perf_counter()
        plan_import("stanford", src).to_store(store, overwrite=True)
        lf = open_lightfield(store)
        console.print(f"imported {src} -> {store} in {time.perf_counter() - t0:.1f} s")
        for r, c in ((8.0, 8.0), (3.5, 12.25), (12.5, 4.75)):
            for mode in ("nearest", "uv", "uvst"):
                p = out / f"lego_uv_{r:g}_{c:g}_{mode}.png"
                write_image(p, render_uv_view(lf, r, c, 0, mode))
                written.append(p)
        p = out / "lego_refocus_aperture5.png"
        write_image(p, render_uv_view(lf, 8.0, 8.0, 0, "uvst", disparity=-1.0, aperture=5))
        written.append(p)
        _lego_predictive(lf, out, written)
        t0 = time.perf_counter()
        cams = orbit_cameras(lf, frames, 256)
        imgs = [render_camera(lf, cam, "uvst") for cam in cams]
        ms = 1e3 * (time.perf_counter() - t0) / frames
        gif = out / "lego_orbit.gif"
        import numpy as np

        write_video(gif, np.stack(imgs), 12.0)
        written.append(gif)
        console.print(f"rendered {frames} orbit frames at {ms:.1f} ms/frame (incl. first-call compile)")
        console.print("[bold]outputs:[/]")
        for p in written:
            console.print(f"  {p}")
