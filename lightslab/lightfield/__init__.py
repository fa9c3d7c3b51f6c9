"""Core layer: slab geometry, the light field model, storage and formats.

See each module's docstring for its conventions (pixel centres, frames, units).
"""

from ._camera import (
    CameraError,
    PinholeCamera,
    SlabPixelMap,
    camera_uvst,
    look_at,
    slab_pixel_map,
)
from ._lightfield import LightField
from ._quad import GeometryError, Quad
from ._slab import LightSlab, axis_affine

__all__ = [
    "CameraError",
    "GeometryError",
    "LightField",
    "LightSlab",
    "PinholeCamera",
    "Quad",
    "SlabPixelMap",
    "axis_affine",
    "camera_uvst",
    "look_at",
    "slab_pixel_map",
]
