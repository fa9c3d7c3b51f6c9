"""Compression (paper section 4): fixed-rate VQ + entropy coding with O(1) random access.

See :mod:`._settings` for the modes, :mod:`._container` for the ``.lfz`` layout and
:mod:`lightslab.lightfield.sources` for the random-access decoder the renderer reads.
"""

from ._api import (
    CompressResult,
    RatioError,
    TargetError,
    candidate_settings,
    compress_lightfield,
    decompress,
    lfz_settings,
    load_lfz,
    max_ratio,
    mse,
    psnr,
    psnr_from_mse,
    raw_bytes,
)
from ._container import (
    CONTAINER_VERSION,
    LfzError,
    header_bytes,
    index_bytes,
    parse_header,
    read_lfz,
    read_lfz_sections,
    save_lfz,
)
from ._container import MAGIC as LFZ_MAGIC
from ._ratecontrol import (
    DEFAULT_BUDGET_S,
    Trial,
    compress_to_ratio,
    compress_to_target,
    settings_label,
    structures,
)
from ._settings import MODES, CompressionSettings
from ._tiles import format_tile, parse_tile
from ._vqcodec import estimate_shear, kmeans, nearest, order_codebook, shear_shifts

__all__ = [
    "CONTAINER_VERSION",
    "DEFAULT_BUDGET_S",
    "LFZ_MAGIC",
    "MODES",
    "CompressResult",
    "CompressionSettings",
    "LfzError",
    "RatioError",
    "TargetError",
    "Trial",
    "candidate_settings",
    "compress_lightfield",
    "compress_to_ratio",
    "compress_to_target",
    "decompress",
    "estimate_shear",
    "format_tile",
    "header_bytes",
    "index_bytes",
    "kmeans",
    "lfz_settings",
    "load_lfz",
    "max_ratio",
    "mse",
    "nearest",
    "order_codebook",
    "parse_header",
    "parse_tile",
    "psnr",
    "psnr_from_mse",
    "raw_bytes",
    "read_lfz",
    "read_lfz_sections",
    "save_lfz",
    "settings_label",
    "shear_shifts",
    "structures",
]
