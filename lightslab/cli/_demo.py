"""`lightslab demo`: the main job end to end on built-in data, printing where outputs are."""

from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Annotated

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


def demo_cmd(
    out: Annotated[Path, typer.Option("--out", "-o", help="output folder")] = Path("out/demo"),
    frames: Annotated[int, typer.Option("--frames", help="orbit frames")] = 24,
) -> None:
    """Import Lego Knights (../shared/datasets), render novel views and an orbit."""
    with user_errors():
        out.mkdir(parents=True, exist_ok=True)
        src = _datasets() / "lego-knights-17x17"
        if not src.is_dir():
            raise FileNotFoundError(f"{src}: Lego Knights dataset not found (set LIGHTSLAB_DATA)")
        store = out / "lego.lf"
        t0 = time.perf_counter()
        plan_import("stanford", src).to_store(store, overwrite=True)
        lf = open_lightfield(store)
        console.print(f"imported {src} -> {store} in {time.perf_counter() - t0:.1f} s")
        written = []
        for r, c in ((8.0, 8.0), (3.5, 12.25), (12.5, 4.75)):
            for mode in ("nearest", "uv", "uvst"):
                p = out / f"lego_uv_{r:g}_{c:g}_{mode}.png"
                write_image(p, render_uv_view(lf, r, c, 0, mode))
                written.append(p)
        p = out / "lego_refocus_aperture5.png"
        write_image(p, render_uv_view(lf, 8.0, 8.0, 0, "uvst", disparity=-1.0, aperture=5))
        written.append(p)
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
