"""`lightslab render` and `lightslab orbit`: novel views from a light field."""

from __future__ import annotations

import shutil
import time
from enum import StrEnum
from pathlib import Path
from typing import Annotated

import numpy as np
import typer
from rich.console import Console

from lightslab.lightfield import LightField, PinholeCamera, VQSource
from lightslab.viewer import orbit_cameras, render_camera, render_uv_view, write_image, write_video

from ._errors import user_errors
from ._open import LF_HELP, has_depth, lfz_note, open_any
from ._usage import CliUsageError, check_input, check_output, staged_output

console = Console(stderr=True, soft_wrap=True)  # one line per message, never wrapped


class ModeChoice(StrEnum):
    nearest = "nearest"
    uv = "uv"
    uvst = "uvst"
    depth = "depth"


def _open(lf_path: Path) -> LightField | VQSource:
    """The light field to render; a .lfz is read in place, and the line says its layout."""
    lf = open_any(lf_path)
    if isinstance(lf, VQSource):
        console.print(lfz_note(lf_path, lf))
    return lf


def register(app: typer.Typer) -> None:
    app.command("render")(render_cmd)
    app.command("orbit")(orbit_cmd)


LfArg = Annotated[Path, typer.Argument(metavar="LF", help=LF_HELP)]
ModeOpt = Annotated[ModeChoice, typer.Option(
    "--mode", help="How samples are interpolated: nearest (the nearest ray), uv (bilinear "
    "between uv samples), uvst (quadrilinear, the smoothest) or depth (uv samples reprojected "
    "through the stored depth channel: run `lightslab depth LF` first).")]
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".tif", ".tiff", ".bmp")


def render_cmd(
    lf_path: LfArg,
    out: Annotated[Path, typer.Option("--out", "-o", help="Image to write (.png, .jpg, .tif).")],
    camera: Annotated[Path | None, typer.Option(
        "--camera", help="CAM.json: fx, fy, cx, cy, width, height, T_world_cam.")] = None,
    uv: Annotated[tuple[float, float] | None, typer.Option(
        "--uv", metavar="R C",
        help="A virtual camera at uv grid row R, column C (fractional).")] = None,
    slab: Annotated[int, typer.Option("--slab", min=0, help="The slab --uv refers to.")] = 0,
    mode: ModeOpt = ModeChoice.uvst,
    disparity: Annotated[float, typer.Option(
        "--disparity", help="Focal plane: st-pixel shift per uv step (0: the st plane).")] = 0.0,
    aperture: Annotated[int, typer.Option(
        "--aperture", min=1, help="Synthetic aperture: average N x N uv samples.")] = 1,
    mipmap: Annotated[bool, typer.Option(
        "--mipmap", help="With --camera: prefilter through the 4D mipmap (the stored one, "
        "see `lightslab mipmap`, else built now; for a .lfz built now from its decoded "
        "samples) so minified views do not alias.")] = False,
) -> None:
    """Render one view: a pinhole camera (--camera) or a uv-plane position (--uv R C).

    Example:
    lightslab render scan.lf --uv 7.5 7.5 --aperture 5 --out refocused.png
    """
    with user_errors():
        if (camera is None) == (uv is None):
            raise CliUsageError("give exactly one of --camera CAM.json or --uv R C")
        check_output(out, suffixes=IMAGE_SUFFIXES)
        if camera is not None:
            check_input(camera, "camera file", "--camera")
        if mipmap and camera is None:
            raise CliUsageError("--mipmap applies to --camera views (a --uv view is never minified)")
        lf = _open(lf_path)
        if mode is ModeChoice.depth and not has_depth(lf):
            raise CliUsageError(f"{lf_path} has no depth channel; compute it first with: "
                                f"lightslab depth {lf_path}")
        if mipmap and isinstance(lf, VQSource):
            console.print(f"--mipmap: {lf_path} holds no mipmap; building one in memory from "
                          "its decoded samples")
        if uv is not None and slab >= len(lf.slabs):
            raise CliUsageError(f"--slab {slab}: {lf_path} has {len(lf.slabs)} slab(s), "
                                f"0..{len(lf.slabs) - 1}")
        t0 = time.perf_counter()
        if camera is not None:
            cam = PinholeCamera.load(camera)
            img = render_camera(lf, cam, mode.value, disparity, aperture, mipmap=mipmap)
        else:
            assert uv is not None
            img = render_uv_view(lf, uv[0], uv[1], slab, mode.value, disparity, aperture)
        dt = time.perf_counter() - t0
        with staged_output(out) as tmp:
            write_image(tmp, img)
        console.print(f"wrote {out} ({img.shape[1]}x{img.shape[0]}, {mode.value}, {1e3 * dt:.0f} ms)")


def orbit_cmd(
    lf_path: LfArg,
    out: Annotated[Path, typer.Option(
        "--out", "-o", help="Animation to write: a .gif, or a .mp4 (needs ffmpeg on PATH).")],
    frames: Annotated[int, typer.Option(
        "--frames", min=1, help="Number of frames around the circle.")] = 36,
    size: Annotated[int, typer.Option(
        "--size", min=8, max=8192, help="Frame width and height in pixels.")] = 256,
    mode: ModeOpt = ModeChoice.uvst,
    fps: Annotated[float, typer.Option(
        "--fps", min=0.1, max=100.0,
        help="Frames per second of the animation (a GIF stores whole centiseconds).")] = 15.0,
) -> None:
    """Render a camera path around the light field: a circle on each slab's uv plane,
    looking at the st quadrilateral's centre, so every frame is inside the slabs' lines.

    The animation is written under a temporary name and renamed when complete: Ctrl-C
    leaves no file.

    Example:
    lightslab orbit scan.lf --frames 72 --fps 24 --out orbit.gif
    """
    with user_errors():
        check_output(out, suffixes=(".gif", ".mp4"))
        if out.suffix.lower() == ".mp4" and shutil.which("ffmpeg") is None:
            raise CliUsageError(f"--out {out}: writing .mp4 needs ffmpeg on PATH; "
                                "install it or give a .gif name")
        lf = _open(lf_path)
        if mode is ModeChoice.depth and not has_depth(lf):
            raise CliUsageError(f"{lf_path} has no depth channel; compute it first with: "
                                f"lightslab depth {lf_path}")
        cams = orbit_cameras(lf, frames, size)
        video = np.empty((len(cams), size, size, 3), np.uint8)
        t0 = time.perf_counter()
        with typer.progressbar(cams, label="rendering orbit", file=None) as bar:
            for i, cam in enumerate(bar):
                video[i] = render_camera(lf, cam, mode.value)
        dt = time.perf_counter() - t0
        with staged_output(out) as tmp:
            write_video(tmp, video, fps)
        console.print(f"wrote {out}: {frames} frames {size}x{size}, {1e3 * dt / frames:.1f} ms/frame")
