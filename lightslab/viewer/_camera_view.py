"""``render_camera``: the public pinhole render, with or without the 4D mipmap (kept apart
from :mod:`._render` so that the mipmap, which renders its levels through
:func:`~._render.render_camera_full`, sits above the renderer with no import cycle)."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from lightslab.lightfield import LightField, PinholeCamera, SampleSource

from ._mipmap import MipMap, render_mipmapped
from ._render import DepthArg, Mode, render_camera_full


def render_camera(
    lf: LightField | SampleSource,
    camera: PinholeCamera,
    mode: Mode | str = "uvst",
    disparity: float = 0.0,
    aperture: int = 1,
    background_rgb: tuple[int, int, int] | None = None,
    depth: DepthArg = None,
    mipmap: bool | MipMap = False,
) -> NDArray[np.uint8]:
    """Render the (H, W, 3) uint8 view of a pinhole camera.

    Slabs are drawn in turn; back-facing slabs are culled; where no slab covers a pixel it
    gets the background colour. Never NaN, never a crash, whatever the pose.

    Mode ``depth`` reprojects the four neighbouring uv samples through per-sample disparity
    (``depth``: one :class:`~lightslab.lightfield.SlabDepth` or ``None`` per slab, default
    ``lf.depth``; see :func:`lightslab.viewer.estimate_depth`) and falls back towards uvst
    with focal plane ``disparity`` where the depth is not trusted; pinhole only (aperture 1).
    A slab drawn without depth raises :class:`RenderError`.

    ``mipmap``: True or a :class:`~lightslab.viewer.MipMap` renders through the 4D mipmap
    (``lightslab.viewer._mipmap``): each pixel blends the prefiltered levels its ray
    footprint calls for, so minified views do not alias (True: the mipmap cached on ``lf``,
    stored with its store, or built now). Not with mode ``depth``.
    """
    if mipmap is not False and mipmap is not None:
        return render_mipmapped(lf, camera, str(mode), mipmap, disparity, aperture,
                                background_rgb).image
    return render_camera_full(lf, camera, mode, disparity, aperture, background_rgb, depth).image
