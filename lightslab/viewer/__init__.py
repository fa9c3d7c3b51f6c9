"""Viewer layer: real-time resampling of light slabs (nearest, uv-bilinear, uvst-quadrilinear)."""

from ._camera_view import render_camera
from ._depth import DepthError, disparity_of_points, estimate_depth
from ._io import write_image, write_video
from ._mipmap import MipMap, build_mipmap, open_mipmap, save_mipmap
from ._orbit import orbit_cameras
from ._reference import render_camera_numpy
from ._render import (
    MODES,
    RenderError,
    RenderResult,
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
    "DepthError",
    "MipMap",
    "RenderError",
    "RenderResult",
    "SourceData",
    "StoreData",
    "ViewerData",
    "ViewerDataError",
    "build_mipmap",
    "disparity_of_points",
    "estimate_depth",
    "open_mipmap",
    "orbit_cameras",
    "render_camera",
    "render_camera_full",
    "render_camera_numpy",
    "render_uv_view",
    "save_mipmap",
    "slab_json",
    "slab_params",
    "viewer_app",
    "write_image",
    "write_video",
]
