"""Core layer: slab geometry, the light field model, storage and formats.

See each module's docstring for its conventions (pixel centres, frames, units).
"""

from ._analytic import AnalyticScene, four_slab_box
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
from ._source import (
    RawSource,
    SampleSource,
    as_source,
    fetch_raw,
    fetch_tagged,
    pack_rgb,
    spread_rgb,
    tagged_src,
    unpack_rgb,
)
from ._store import (
    MANIFEST_NAME,
    LightFieldStore,
    StoreError,
    image_checksum,
    open_lightfield,
    save_lightfield,
)
from ._vq import (
    VQSource,
    VQStage,
    fetch_vq,
    fetch_vq2_2222,
    fetch_vq2_pow2,
    fetch_vq_1122,
    fetch_vq_2222,
    fetch_vq_multi,
    fetch_vq_pow2,
)

__all__ = [
    "MANIFEST_NAME",
    "AnalyticScene",
    "CameraError",
    "GeometryError",
    "LightField",
    "LightFieldStore",
    "LightSlab",
    "PinholeCamera",
    "Quad",
    "RawSource",
    "SampleSource",
    "SlabPixelMap",
    "StoreError",
    "VQSource",
    "VQStage",
    "as_source",
    "axis_affine",
    "camera_uvst",
    "fetch_raw",
    "fetch_tagged",
    "fetch_vq",
    "fetch_vq2_2222",
    "fetch_vq2_pow2",
    "fetch_vq_1122",
    "fetch_vq_2222",
    "fetch_vq_multi",
    "fetch_vq_pow2",
    "four_slab_box",
    "image_checksum",
    "look_at",
    "open_lightfield",
    "pack_rgb",
    "save_lightfield",
    "slab_pixel_map",
    "spread_rgb",
    "tagged_src",
    "unpack_rgb",
]
