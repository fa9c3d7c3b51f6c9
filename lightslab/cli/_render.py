"""`lightslab render` and `lightslab orbit`: novel views from a light field."""

from __future__ import annotations

import time
from enum import StrEnum
from pathlib import Path
from typing import Annotated

import numpy as np
import typer
from rich.console import Console

from lightslab.lightfield import PinholeCamera
from lightslab.lightfield.formats import load_lightfield
from lightslab.viewer import orbit_cameras, render_camera, render_uv_view, write_image, write_video

from ._errors import user_errors

console = Console(stderr=True)


class ModeChoice(StrEnum):
    nearest = "nearest"
    uv = "uv"
    uvst = "uvst"


def register(app: typer.Typer) -> None:
    app.command("render")(render_cmd)
    app.command("orbit")(orbit_cmd)


def render_cmd(
    lf_path: Annotated[Path, typer.Argument(metavar="LF", help="light field store, .lid or Stanford folder")],
    out: Annotated[Path, typer.Option("--out", "-o", help="output image (.png, .jpg)")],
    camera: Annotated[
        Path | None, typer.Option("--camera", help="CAM.json: fx, fy, cx, cy, width, height, T_world_cam")
    ] = None,
    uv: Annotated[
        tuple[float, float] | None,
        typer.Option("--uv", help="virtual camera at uv grid row R, column C (fractional)"),
    ] = None,
    slab: Annotated[int, typer.Option("--slab", help="slab for --uv")] = 0,
    mode: Annotated[ModeChoice, typer.Option("--mode", help="interpolation")] = ModeChoice.uvst,
    disparity: Annotated[
        float, typer.Option("--disparity", help="focal plane: st-pixel shift per uv step (0 = st)")
    ] = 0.0,
    aperture: Annotated[int, typer.Option("--aperture", help="synthetic aperture, N x N uv samples")] = 1,
) -> None:
    """Render one view: a pinhole camera (--camera) or a uv-plane position (--uv R C)."""
    with user_errors():
        if (camera is None) == (uv is None):
            raise ValueError("give exactly one of --camera CAM.json or --uv R C")
        lf = load_lightfield(lf_path)
        t0 = time.perf_counter()
        if camera is not None:
            cam = PinholeCamera.load(camera)
            img = render_camera(lf, cam, mode.value, disparity, aperture)
        else:
            assert uv is not None
            img = render_uv_view(lf, uv[0], uv[1], slab, mode.value, disparity, aperture)
        dt = time.perf_counter() - t0
        write_image(out, img)
        console.print(f"wrote {out} ({img.shape[1]}x{img.shape[0]}, {mode.value}, {1e3 * dt:.0f} ms)")


def orbit_cmd(
    lf_path: Annotated[Path, typer.Argument(metavar="LF", help="light field store, .lid or Stanford folder")],
    out: Annotated[Path, typer.Option("--out", "-o", help="orbit.gif or orbit.mp4")],
    frames: Annotated[int, typer.Option("--frames", help="number of frames")] = 36,
    size: Annotated[int, typer.Option("--size", help="frame width and height in pixels")] = 256,
    mode: Annotated[ModeChoice, typer.Option("--mode")] = ModeChoice.uvst,
    fps: Annotated[float, typer.Option("--fps")] = 15.0,
) -> None:
    """Render a camera path around the light field: a circle on each slab's uv plane,
    looking at the st quadrilateral's centre, so every frame is inside the slabs' lines."""
    with user_errors():
        if frames < 1:
            raise ValueError("--frames must be at least 1")
        lf = load_lightfield(lf_path)
        cams = orbit_cameras(lf, frames, size)
        imgs = []
        t0 = time.perf_counter()
        with typer.progressbar(cams, label="rendering orbit", file=None) as bar:
            for cam in bar:
                imgs.append(render_camera(lf, cam, mode.value))
        dt = time.perf_counter() - t0
        write_video(out, np.stack(imgs), fps)
        console.print(f"wrote {out}: {frames} frames {size}x{size}, {1e3 * dt / frames:.1f} ms/frame")
