"""RGB forms every fetch works in, and the lane arithmetic the VQ kernels share.

* *packed*: ``np.uint32`` ``r | g << 8 | b << 16`` (4 bytes a sample: what the compressed
  layouts store and what ``fetch_many`` returns);
* *lanes*: ``np.uint64`` 16-bit lanes ``r | g << 16 | b << 32`` (what the renderer blends:
  three channels with one multiply);
* *biased lanes*: ``int64`` lanes ``(r + LANE_BIAS) | (g + LANE_BIAS) << 16 | ...`` per VQ
  stage, so signed residuals of several stages add lane-wise without borrows; the sum is
  unbiased and clamped once (:func:`unbias_lanes`).
"""

from __future__ import annotations

import numba as nb
import numpy as np
from numpy.typing import NDArray

LANE_ONES = np.uint64(1 | (1 << 16) | (1 << 32))  # 1 in each of the three 16-bit lanes
LANE_BIAS = 1024
MAX_STAGES = 8  # keeps summed lanes below 0x8000 + bias (see unbias_lanes)


def pack_rgb(img: NDArray[np.uint8]) -> NDArray[np.uint32]:
    """(..., 3) uint8 -> (...) uint32 ``r | g << 8 | b << 16``."""
    a = np.ascontiguousarray(img)
    out = a[..., 0].astype(np.uint32)
    out |= a[..., 1].astype(np.uint32) << 8
    out |= a[..., 2].astype(np.uint32) << 16
    return out


def unpack_rgb(packed: NDArray[np.uint32]) -> NDArray[np.uint8]:
    """(...) uint32 ``r | g << 8 | b << 16`` -> (..., 3) uint8."""
    p = np.asarray(packed, dtype=np.uint32)
    return np.stack([(p >> s) & 0xFF for s in (0, 8, 16)], axis=-1).astype(np.uint8)


def spread_rgb(img: NDArray[np.uint8]) -> NDArray[np.uint64]:
    """(..., 3) uint8 -> (...) uint64 lanes ``r | g << 16 | b << 32``."""
    a = np.ascontiguousarray(img)
    out = a[..., 0].astype(np.uint64)
    out |= a[..., 1].astype(np.uint64) << np.uint64(16)
    out |= a[..., 2].astype(np.uint64) << np.uint64(32)
    return out


@nb.njit(inline="always", cache=True)
def spread_packed(p: np.uint32) -> np.uint64:
    """Packed ``r | g << 8 | b << 16`` -> lanes ``r | g << 16 | b << 32``."""
    q = np.uint64(p)
    return (
        (q & np.uint64(0xFF))
        | ((q & np.uint64(0xFF00)) << np.uint64(8))
        | ((q & np.uint64(0xFF0000)) << np.uint64(16))
    )


@nb.njit(inline="always", cache=True)
def unbias_lanes(acc: np.int64, n_stages: int) -> np.uint64:
    """Summed biased 16-bit lanes of ``n_stages`` stages -> clamped lanes ``r | g << 16 |
    b << 32`` (the renderer's form): ``min(max(lane - n_stages * LANE_BIAS, 0), 255)``.

    Branch-free SWAR on all three lanes at once, carry-free while every lane stays below
    ``0x8000 + bias`` (``n_stages <= MAX_STAGES``): fewer instructions per fetch lets more
    random loads overlap, which is what random access and rendering wait on.
    """
    a = np.uint64(acc)
    t = a + np.uint64(0x8000 - n_stages * LANE_BIAS) * LANE_ONES  # bit 15 set: lane >= bias
    keep = ((t >> np.uint64(15)) & LANE_ONES) * np.uint64(0xFFFF)
    v = t & keep & (np.uint64(0x7FFF) * LANE_ONES)  # lane - bias, or 0 where negative
    over = (((v + np.uint64(0x7F00) * LANE_ONES) >> np.uint64(15)) & LANE_ONES) * np.uint64(0xFFFF)
    return (v | over) & (np.uint64(0xFF) * LANE_ONES)


@nb.njit(inline="always", cache=True)
def lanes_to_packed(lanes: np.uint64) -> np.uint32:
    return np.uint32(
        (lanes & np.uint64(0xFF))
        | ((lanes >> np.uint64(8)) & np.uint64(0xFF00))
        | ((lanes >> np.uint64(16)) & np.uint64(0xFF0000))
    )


@nb.njit(inline="always", cache=True)
def unbias_pack(acc: np.int64, n_stages: int) -> np.uint32:
    """As :func:`unbias_lanes`, packed ``r | g << 8 | b << 16``."""
    return lanes_to_packed(unbias_lanes(acc, n_stages))

