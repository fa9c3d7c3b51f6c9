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

from ._source import (
    RawSource,
    SampleSource,
    as_source,
    fetch_raw,
    fetch_tagged,
    pack_rgb,
    tagged_src,
    unpack_rgb,
)

__all__ += ["RawSource", "SampleSource", "as_source", "fetch_raw", "fetch_tagged", "pack_rgb", "tagged_src", "unpack_rgb"]

from ._vq import (  # noqa: E402
    VQSource,
    VQStage,
    fetch_vq,
    fetch_vq2_2222,
    fetch_vq2_pow2,
    fetch_vq_2222,
    fetch_vq_multi,
    fetch_vq_pow2,
)

__all__ += [
    "VQSource",
    "VQStage",
    "fetch_vq",
    "fetch_vq2_2222",
    "fetch_vq2_pow2",
    "fetch_vq_2222",
    "fetch_vq_multi",
    "fetch_vq_pow2",
]

from ._analytic import AnalyticScene, four_slab_box

__all__ += ["AnalyticScene", "four_slab_box"]

from ._store import (  # noqa: E402
    LightFieldStore,
    StoreError,
    image_checksum,
    open_lightfield,
    save_lightfield,
)

__all__ += ["LightFieldStore", "StoreError", "image_checksum", "open_lightfield", "save_lightfield"]
