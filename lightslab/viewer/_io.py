"""Writing rendered images and camera paths."""

from __future__ import annotations

import shutil
from pathlib import Path

import imageio.v3 as iio
import numpy as np
from numpy.typing import NDArray

from lightslab.lightfield import LightslabError


class MediaError(LightslabError, ValueError):
    """An image or video path this module cannot write (suffix, missing encoder)."""


def write_image(path: str | Path, rgb: NDArray[np.uint8]) -> None:
    """Write an (H, W, 3) uint8 RGB image; the format follows the suffix."""
    p = Path(path)
    if p.suffix.lower() not in {".png", ".jpg", ".jpeg", ".tif", ".tiff", ".bmp"}:
        raise MediaError(f"{p}: unsupported image suffix {p.suffix!r} (use .png or .jpg)")
    p.parent.mkdir(parents=True, exist_ok=True)
    iio.imwrite(p, rgb)


def write_video(path: str | Path, frames: NDArray[np.uint8], fps: float = 15.0) -> None:
    """Write (N, H, W, 3) frames as an animated GIF or (with ffmpeg) an MP4."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    suffix = p.suffix.lower()
    if suffix == ".gif":
        iio.imwrite(p, frames, extension=".gif", duration=1000.0 / fps, loop=0)
    elif suffix == ".mp4":
        if shutil.which("ffmpeg") is None:
            raise MediaError(f"{p}: writing .mp4 needs ffmpeg on PATH; use .gif instead")
        import subprocess

        _n, h, w, _ = frames.shape
        cmd = [
            "ffmpeg",
            "-y",
            "-loglevel",
            "error",
            "-f",
            "rawvideo",
            "-pix_fmt",
            "rgb24",
            "-s",
            f"{w}x{h}",
            "-r",
            f"{fps}",
            "-i",
            "-",
            "-pix_fmt",
            "yuv420p",
            "-vf",
            "pad=ceil(iw/2)*2:ceil(ih/2)*2",
            str(p),
        ]
        subprocess.run(cmd, input=np.ascontiguousarray(frames).tobytes(), check=True)
    else:
        raise MediaError(f"{p}: unsupported video suffix {p.suffix!r} (use .gif or .mp4)")
