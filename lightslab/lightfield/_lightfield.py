"""An in-memory light field: several slabs, drawn in turn (paper section 5)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ._depthchannel import SlabDepth
from ._quad import GeometryError
from ._slab import LightSlab


@dataclass
class LightField:
    """Slabs plus their samples.

    ``samples[k]`` has shape ``slabs[k].shape + (C,)`` (``(NV, NU, NT, NS, C)``), dtype
    uint8, C = 3 (RGB). It may be any array-like (numpy, zarr); renderers convert it.
    ``metadata`` holds provenance and importer-specific facts (JSON-serialisable).
    ``depth``: None (no depth channel) or one entry per slab, a :class:`SlabDepth` (per-sample
    disparity in st pixels per uv step, see :mod:`._depthchannel`) or None for a slab
    without depth.
    """

    slabs: list[LightSlab]
    samples: list[Any]
    metadata: dict[str, Any] = field(default_factory=dict)
    background_rgb: tuple[int, int, int] = (0, 0, 0)
    depth: list[SlabDepth | None] | None = None

    def __post_init__(self) -> None:
        if len(self.slabs) != len(self.samples):
            raise GeometryError(f"{len(self.slabs)} slabs but {len(self.samples)} sample arrays")
        for slab, arr in zip(self.slabs, self.samples, strict=True):
            want = slab.shape
            if tuple(arr.shape[:4]) != want or len(arr.shape) != 5:
                raise GeometryError(
                    f"{slab.name}: samples have shape {tuple(arr.shape)}, but the slab's "
                    f"sample counts need {(*want, 'C')}"
                )
        if self.depth is not None:
            check_depth(self.slabs, self.depth)

    @property
    def n_samples(self) -> int:
        """Total number of (u, v, s, t) samples over all slabs."""
        return int(sum(np.prod(s.shape) for s in self.slabs))

    def sample_array(self, k: int) -> NDArray[np.uint8]:
        return np.asarray(self.samples[k])

    @property
    def has_depth(self) -> bool:
        """True when at least one slab carries a depth channel."""
        return self.depth is not None and any(d is not None for d in self.depth)


def check_depth(slabs: list[LightSlab], depth: list[SlabDepth | None]) -> None:
    """Raise :class:`GeometryError` unless ``depth`` has one entry per slab, each None or a
    :class:`SlabDepth` of the slab's shape ``(NV, NU, NT, NS)``."""
    if len(depth) != len(slabs):
        raise GeometryError(f"{len(slabs)} slabs but {len(depth)} depth entries")
    for slab, d in zip(slabs, depth, strict=True):
        if d is None:
            continue
        if not isinstance(d, SlabDepth):
            raise GeometryError(f"{slab.name}: depth must be a SlabDepth or None, got {type(d)}")
        if tuple(d.disparity.shape) != slab.shape:
            raise GeometryError(
                f"{slab.name}: depth has shape {tuple(d.disparity.shape)}, but the slab's "
                f"sample counts need {slab.shape} (NV, NU, NT, NS)"
            )
