"""Viewer layer: real-time resampling of light slabs (nearest, uv-bilinear, uvst-quadrilinear)."""

from ._io import write_image, write_video
from ._orbit import orbit_cameras
from ._reference import render_camera_numpy
from ._render import (
    MODES,
    RenderError,
    RenderResult,
    render_camera,
    render_camera_full,
    render_uv_view,
    slab_params,
)
from ._web import (
    SourceData,
    StoreData,
    ViewerData,
    ViewerDataError,
    slab_json,
    viewer_app,
)

__all__ = [
    "MODES",
    "RenderError",
    "RenderResult",
    "SourceData",
    "StoreData",
    "ViewerData",
    "ViewerDataError",
    "orbit_cameras",
    "render_camera",
    "render_camera_full",
    "render_camera_numpy",
    "render_uv_view",
    "slab_json",
    "slab_params",
    "viewer_app",
    "write_image",
    "write_video",
]
