"""Encoder side of predictive VQ: reference views, disparity search, residuals.

Each slab's references are its chosen views plus, last, a flat grey image (lossless, a
few bytes): a block that no view predicts well (occlusions, views too far apart) takes it,
so its residual is the signal itself, as in plain VQ, instead of a worse-than-nothing
prediction error.

The model and its conventions are in :mod:`lightslab.lightfield.sources` (``_prediction``). Reference images
are WebP-coded (OpenCV, lossy at ``ref_quality`` 1..100; above 100 lossless, OpenCV's
convention) and the
prediction is computed from the *decoded* references, exactly as a decoder will.
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass, replace
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from lightslab.lightfield import LightField, LightslabError
from lightslab.lightfield.sources import (
    MAX_REFS,
    ViewPrediction,
    block_grid_shape,
    predict_slab,
    search_entries,
)

from ._settings import CompressionSettings

MAX_CANDIDATE_REFS = 4


class RefCodecError(LightslabError, ValueError):
    """A reference image that cannot be coded or decodes differently than it was coded."""


def ref_positions(n: int, spacing: int) -> NDArray[np.int64]:
    """uv indices of the reference views along an axis of ``n`` views: the centre (rounded
    up) of each of ``k`` runs of consecutive views.

    On a multiple of ``spacing`` the runs are the ``spacing``-view runs, so the farthest
    view is ``spacing // 2`` from its reference. Any other ``n`` keeps that bound with as
    few references as it allows: ``k = n // spacing`` runs when each then holds at most
    ``2 * (spacing // 2) + 1`` views (a 17-view axis at spacing 8: two runs, 8 and 9 views,
    references 4 and 12), else ``ceil(n / spacing)``. Runs differ in length by at most one
    view, the longer ones last, so the leading references sit where the nearest multiple
    grid puts them.
    """
    if n < 1 or spacing < 1:
        raise ValueError(f"ref_positions: need n >= 1 views and spacing >= 1, got {n}, {spacing}")
    longest = 2 * (spacing // 2) + 1
    k = n // spacing
    if k < 1 or -(-n // k) > longest:
        k = -(-n // spacing)
    q, r = divmod(n, k)
    length = np.full(k, q, dtype=np.int64)
    length[k - r:] += 1
    start = np.concatenate([[0], np.cumsum(length)[:-1]])
    return (start + length // 2).astype(np.int64)


def encode_ref(img_rgb: NDArray[np.uint8], quality: int) -> bytes:
    params = [cv2.IMWRITE_WEBP_QUALITY, int(max(1, quality))]
    ok, buf = cv2.imencode(".webp", np.ascontiguousarray(img_rgb[..., ::-1]), params)
    if not ok:
        raise RefCodecError("OpenCV could not WebP-encode a reference view")
    return bytes(buf.tobytes())


def decode_ref(blob: bytes, shape: tuple[int, int]) -> NDArray[np.uint8]:
    img = cv2.imdecode(np.frombuffer(blob, np.uint8), cv2.IMREAD_COLOR)
    if img is None or img.shape[:2] != shape:
        got = None if img is None else img.shape
        raise RefCodecError(f"a reference view does not decode to {shape} (got {got})")
    return np.ascontiguousarray(img[..., ::-1], dtype=np.uint8)


def ref_crc(img: NDArray[np.uint8]) -> int:
    return zlib.crc32(np.ascontiguousarray(img, np.uint8).tobytes())


@dataclass
class Prediction:
    """What the encoder made: the prediction, the WebP bytes of every reference, and per
    slab the residual (samples - prediction) as int16."""

    view: ViewPrediction
    blobs: list[list[bytes]]
    residuals: list[NDArray[np.int16]]


def _candidates(nvb: int, nub: int, block_uv: int, ref_uv: NDArray[np.int64],
                n_disp: int) -> NDArray[np.int64]:
    """Per uv block: the nearest views among the references (up to 4) times every
    disparity, smallest |d| first (ties keep the nearer reference), then the flat
    reference (the last one) at d = 0, for blocks no view predicts."""
    dz = (n_disp - 1) // 2
    d_order = sorted(range(n_disp), key=lambda i: (abs(i - dz), i))
    views = ref_uv[:-1]
    flat = len(ref_uv) - 1
    m = min(MAX_CANDIDATE_REFS, len(views))
    out = np.full((nvb * nub, m * n_disp + 1), -1, dtype=np.int64)
    for bv in range(nvb):
        for bu in range(nub):
            cv = bv * block_uv + (block_uv - 1) / 2
            cu = bu * block_uv + (block_uv - 1) / 2
            dist = np.hypot(views[:, 0] - cv, views[:, 1] - cu)
            near = np.argsort(dist, kind="stable")[:m]
            out[bv * nub + bu] = [(int(r) << 8) | d for d in d_order for r in near] + [
                (flat << 8) | dz]
    return out


FLAT_LEVEL = 128


def build_prediction(lf: LightField, s: CompressionSettings) -> Prediction:
    refs, ref_uvs, blobs, entries = [], [], [], []
    for k, slab in enumerate(lf.slabs):
        nv, nu, nt, ns = slab.shape
        a = np.asarray(lf.samples[k])[..., :3]
        uv = np.array([(iv, iu) for iv in ref_positions(nv, s.ref_spacing)
                       for iu in ref_positions(nu, s.ref_spacing)], dtype=np.int64)
        if len(uv) > MAX_REFS - 1:
            raise ValueError(f"{slab.name}: ref_spacing={s.ref_spacing} gives {len(uv)} "
                             f"reference views; at most {MAX_REFS - 1} fit (raise ref_spacing)")
        bl = [encode_ref(np.ascontiguousarray(a[iv, iu], np.uint8), s.ref_quality)
              for iv, iu in uv]
        # a flat grey "reference" last: predicting nothing beats predicting badly
        bl.append(encode_ref(np.full((nt, ns, 3), FLAT_LEVEL, np.uint8), 101))
        uv = np.concatenate([uv, np.zeros((1, 2), np.int64)])
        blobs.append(bl)
        refs.append(np.stack([decode_ref(b, (nt, ns)) for b in bl]))
        ref_uvs.append(uv)
    grids = [lf.slabs[k].shape for k in range(len(lf.slabs))]
    entries = [np.zeros(block_grid_shape(g, s.pred_block_uv, s.pred_block), np.uint16)
               for g in grids]
    view = ViewPrediction(refs, ref_uvs, entries, s.pred_block_uv, s.pred_block, s.n_disp,
                          s.phase)
    view.validate(list(lf.slabs))
    lanes, _, tab, pm = view.numba_parts(list(lf.slabs))
    found = []
    for k in range(len(lf.slabs)):
        a = np.ascontiguousarray(np.asarray(lf.samples[k])[..., :3], dtype=np.uint8)
        nvb, nub = entries[k].shape[:2]
        cands = _candidates(nvb, nub, s.pred_block_uv, ref_uvs[k], s.n_disp)
        found.append(search_entries(a, lanes, tab, pm, k, cands))
    view = replace(view, entries=found)
    # same shapes, so the same offsets: only the entry array changes
    ent = np.concatenate([np.ascontiguousarray(e, np.uint16).ravel() for e in found])
    residuals = []
    for k in range(len(lf.slabs)):
        pred = predict_slab(lanes, ent, tab, pm, k)
        a = np.asarray(lf.samples[k])[..., :3].astype(np.int16)
        residuals.append(a - pred)
    return Prediction(view, blobs, residuals)


def residual_field(lf: LightField, pred: Prediction) -> LightField:
    return LightField(list(lf.slabs), list(pred.residuals), dict(lf.metadata),
                      background_rgb=lf.background_rgb)


def prediction_stats(pred: Prediction) -> dict[str, Any]:
    """Bytes of the references and the squared error of the prediction alone."""
    sse = sum(float(np.square(r.astype(np.int64)).sum()) for r in pred.residuals)
    n = sum(r.size for r in pred.residuals)
    return {"ref_bytes": sum(len(b) for bl in pred.blobs for b in bl),
            "pred_mse": sse / max(1, n)}
