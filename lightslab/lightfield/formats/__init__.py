"""Light field file formats: Stanford archive folders and lightpack ``.lid`` files.

Each importer has a ``plan_*`` (scan the files, build the geometry, read nothing big), a
``read_*`` (everything into a :class:`~lightslab.lightfield.LightField`) and the plan's
``to_store`` (stream the images into a store). Exporters are ``write_*``. See each module's
docstring for its geometry and sample conventions.
"""

from ._images import (
    READABLE_SUFFIXES,
    WRITABLE_SUFFIXES,
    FormatError,
    ImageRef,
    ImportPlan,
    read_image,
    write_image_file,
)
from ._lightpack import (
    LIGHTPACK_IMAGE_SUFFIXES,
    LidSlab,
    lid_slab_geometry,
    parse_lid,
    plan_lightpack,
    read_lightpack,
    write_lightpack,
)
from ._load import load_lightfield, plan_import
from ._stanford import (
    STANFORD_GEOMETRY,
    plan_stanford,
    read_stanford,
    stanford_file_names,
    stanford_slab,
    write_stanford,
)

__all__ = [
    "LIGHTPACK_IMAGE_SUFFIXES",
    "READABLE_SUFFIXES",
    "STANFORD_GEOMETRY",
    "WRITABLE_SUFFIXES",
    "FormatError",
    "ImageRef",
    "ImportPlan",
    "LidSlab",
    "lid_slab_geometry",
    "load_lightfield",
    "parse_lid",
    "plan_import",
    "plan_lightpack",
    "plan_stanford",
    "read_image",
    "read_lightpack",
    "read_stanford",
    "stanford_file_names",
    "stanford_slab",
    "write_image_file",
    "write_lightpack",
    "write_stanford",
]
