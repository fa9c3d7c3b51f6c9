"""Sample sources: what the renderer reads samples from, raw or vector-quantised.

Each module names one job: :mod:`._dispatch` (the :class:`SampleSource` protocol and the
cached kind dispatch compiled loops read through), :mod:`._lanes` (packed RGB and lane
arithmetic), :mod:`._raw` (uncompressed samples), :mod:`._stage` (a VQ stage and its tiled
grid), :mod:`._vqkernels` (fetches without prediction), :mod:`._prediction` (the view
prediction), :mod:`._predictive` (its fetches), :mod:`._cells` (the cell form and its
fix-ups), :mod:`._batch` (decoding and batch random access), :mod:`._layouts` (the table of
layouts a VQ source is read in) and :mod:`._vq` (:class:`VQSource`). The numba kernels stay
inside this package; everything else reads through :func:`fetch_tagged` or the sources'
methods. ``predict_slab`` and ``search_entries`` are the prediction encoder's kernels.
"""

from ._dispatch import FetchSource, SampleSource, fetch_tagged, tagged_src
from ._lanes import LANE_BIAS, MAX_STAGES, pack_rgb, spread_rgb, unpack_rgb
from ._layouts import LAYOUTS
from ._prediction import (
    MAX_DISP,
    MAX_REFS,
    PHASE_STEPS,
    ViewPrediction,
    block_grid_shape,
    predict_slab,
    search_entries,
    shift_tables,
)
from ._prefetch import prefetch
from ._raw import RawSource, as_source
from ._stage import MAX_TILE_SAMPLES, Tile, VQStage, tiled_grid_shape
from ._vq import VQSource, warp_budget

__all__ = [
    "LANE_BIAS",
    "LAYOUTS",
    "MAX_DISP",
    "MAX_REFS",
    "MAX_STAGES",
    "MAX_TILE_SAMPLES",
    "PHASE_STEPS",
    "FetchSource",
    "RawSource",
    "SampleSource",
    "Tile",
    "VQSource",
    "VQStage",
    "ViewPrediction",
    "as_source",
    "block_grid_shape",
    "fetch_tagged",
    "pack_rgb",
    "predict_slab",
    "prefetch",
    "search_entries",
    "shift_tables",
    "spread_rgb",
    "tagged_src",
    "tiled_grid_shape",
    "unpack_rgb",
    "warp_budget",
]
