"""Depth channel codec for ``.lfz``: per-sample disparity and confidence, one section per view.

Per slab with depth (:class:`~lightslab.lightfield.SlabDepth`, disparity in st pixels per uv
step), the disparity is quantised to 16 bits over the slab's range ``[lo, hi]``::

    q = rint((disparity - lo) / step),  step = max((hi - lo) / 65535, min_step)
    (step 1 when hi == lo)

so the decoded disparity is within ``step / 2`` of the original (non-finite values decode
as ``lo`` with confidence 0). ``min_step`` (header; default :data:`MIN_STEP`, 1/64 st pixel
per uv step) keeps estimation noise below anything a renderer can show out of the file: a
disparity error of 1/128 moves a reprojected sample by at most 1/256 st pixel half a uv step
away; on the simulated scene's estimate it takes the channel from 9.1 to 5.1 bits per
sample. The confidence, clipped to ``[0, 1]``, is quantised to 8 bits (``rint(255 c)``,
error at most 1/510).

Each uv view ``(iv, iu)`` (its ``(NT, NS)`` image, rows top-first) is one section, so any
view decodes alone (random access per view): ``q`` delta-coded along each row (modulo
2**16: disparity is piecewise smooth, so the differences are mostly near 0), stored as two
byte planes (high bytes, then low bytes), then the 8-bit confidence; ``3 NT NS`` raw bytes,
entropy-coded with zstd. Views are stored row-major (``iv`` outer, ``iu`` inner).
"""

from __future__ import annotations

from typing import Literal

import numpy as np
from numpy.typing import NDArray
from pydantic import BaseModel, ConfigDict, Field

from lightslab.lightfield import SlabDepth

DEPTH_CODEC = "q16-rowdelta-planes+q8"
Q16 = 65535
#: Default smallest quantisation step of the disparity (st pixels per uv step).
MIN_STEP = 1.0 / 64.0


class DepthHeader(BaseModel):
    """The ``depth`` entry of a ``.lfz`` header: codec and per-slab quantisation range."""

    model_config = ConfigDict(extra="forbid")
    codec: Literal["q16-rowdelta-planes+q8"]
    entropy: Literal["zstd"] = "zstd"
    #: per slab: ``[lo, hi]`` of its disparity, or None for a slab without depth
    ranges: list[list[float] | None] = Field(min_length=1)
    #: smallest quantisation step (module docstring)
    min_step: float = Field(default=MIN_STEP, ge=0.0, le=1.0)


def depth_range(disparity: NDArray[np.float32]) -> tuple[float, float]:
    """Finite ``(min, max)`` of a disparity array; ``(0, 0)`` when nothing is finite."""
    finite = disparity[np.isfinite(disparity)]
    if finite.size == 0:
        return 0.0, 0.0
    return float(finite.min()), float(finite.max())


def _step(lo: float, hi: float, min_step: float) -> float:
    return max((hi - lo) / Q16, min_step) if hi > lo else 1.0


def encode_view(
    disparity: NDArray[np.float32],
    confidence: NDArray[np.float32],
    lo: float,
    hi: float,
    min_step: float = MIN_STEP,
) -> bytes:
    """Raw section bytes of one ``(NT, NS)`` view (module docstring)."""
    d = np.asarray(disparity, dtype=np.float64)
    bad = ~np.isfinite(d)
    q = np.rint((np.where(bad, lo, d) - lo) / _step(lo, hi, min_step))
    q = np.clip(q, 0, Q16).astype(np.uint16)
    delta = q.copy()
    delta[:, 1:] = q[:, 1:] - q[:, :-1]  # uint16 arithmetic wraps: modulo 2**16
    c = np.where(bad, 0.0, np.clip(np.nan_to_num(confidence, nan=0.0), 0.0, 1.0))
    c8 = np.rint(c * 255.0).astype(np.uint8)
    return (
        (delta >> 8).astype(np.uint8).tobytes()
        + (delta & 0xFF).astype(np.uint8).tobytes()
        + c8.tobytes()
    )


def decode_view(
    raw: bytes, shape: tuple[int, int], lo: float, hi: float, min_step: float = MIN_STEP
) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
    """``(disparity, confidence)`` float32 ``(NT, NS)`` of one view's raw section bytes."""
    nt, ns = shape
    n = nt * ns
    if len(raw) != 3 * n:
        raise ValueError(f"depth view has {len(raw)} bytes, expected {3 * n}")
    b = np.frombuffer(raw, np.uint8)
    delta = ((b[:n].astype(np.uint16) << 8) | b[n : 2 * n].astype(np.uint16)).reshape(nt, ns)
    q = np.cumsum(delta, axis=1, dtype=np.uint16)  # wraps back modulo 2**16
    disparity = (lo + q.astype(np.float64) * _step(lo, hi, min_step)).astype(np.float32)
    confidence = (b[2 * n :].astype(np.float32) / np.float32(255.0)).reshape(nt, ns)
    return disparity, confidence


def encode_slab(depth: SlabDepth, min_step: float = MIN_STEP) -> tuple[list[float], list[bytes]]:
    """``([lo, hi], raw bytes per view, row-major)`` of one slab's depth."""
    lo, hi = depth_range(depth.disparity)
    nv, nu = depth.disparity.shape[:2]
    views = [
        encode_view(depth.disparity[iv, iu], depth.confidence[iv, iu], lo, hi, min_step)
        for iv in range(nv)
        for iu in range(nu)
    ]
    return [lo, hi], views


def decode_slab(
    views: list[bytes],
    shape: tuple[int, int, int, int],
    lo: float,
    hi: float,
    min_step: float = MIN_STEP,
) -> SlabDepth:
    """A slab's :class:`SlabDepth` from its views' raw bytes (row-major)."""
    nu, nt, ns = shape[1:]
    disparity = np.empty(shape, np.float32)
    confidence = np.empty(shape, np.float32)
    for i, raw in enumerate(views):
        iv, iu = divmod(i, nu)
        disparity[iv, iu], confidence[iv, iu] = decode_view(raw, (nt, ns), lo, hi, min_step)
    return SlabDepth(disparity, confidence)


def max_disparity_error(lo: float, hi: float, min_step: float = MIN_STEP) -> float:
    """Largest |decoded - original| disparity for finite values in ``[lo, hi]``."""
    return 0.5 * _step(lo, hi, min_step) if hi > lo else 0.0
