"""Per-sample depth of one slab, as the renderer's disparity.

Convention (the renderer's ``disparity`` parameter, ``lightslab.viewer``): the disparity ``D``
of sample ``(iv, iu, r, c)`` is the shift, in st columns per uv column step, that maps the
scene point seen by that sample into the neighbouring uv samples' images: uv sample
``(iu', iv')`` sees the same point at st pixel ``(c + D * col_step * (iu' - iu), r + D *
row_step * (iv' - iv))`` with ``(col_step, row_step) = slab.disparity_steps()``: the signs of
``slab.disparity_signs()``, the row scaled by ``slab.disparity_row_ratio()`` (1 for square
sampling), so that one ``D`` is one depth on both axes. ``D == 0`` is a point on the st
plane, positive ``D`` a point beyond it (seen from the uv plane).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray


@dataclass(frozen=True)
class SlabDepth:
    """Disparity and its confidence for every sample of one slab.

    ``disparity``: float32 ``(NV, NU, NT, NS)``, st pixels per uv step (module docstring).
    ``confidence``: float32 ``(NV, NU, NT, NS)`` in ``[0, 1]``: 1 where the estimate is
    reliable, 0 where a renderer should fall back to the fixed focal plane (low texture,
    occlusion boundaries).
    """

    disparity: NDArray[np.float32]
    confidence: NDArray[np.float32]

    def __post_init__(self) -> None:
        if self.disparity.ndim != 4 or self.disparity.shape != self.confidence.shape:
            raise ValueError(
                f"SlabDepth: disparity {self.disparity.shape} and confidence "
                f"{self.confidence.shape} must both be (NV, NU, NT, NS)"
            )
