"""Public compression API: ``compress_lightfield``, ``load_lfz``, ``psnr``, target ratios.

Conventions: the compression ratio counts raw bytes, 3 per RGB sample over all slabs,
divided by the ``.lfz`` file's size; PSNR is ``10 log10(255^2 / MSE)`` with the MSE over
every RGB sample value of every slab (Table III), against the samples that were compressed.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from lightslab.lightfield import LightField, LightslabError, Tile, VQSource, unpack_rgb

from ._container import _PRE, read_lfz, save_lfz
from ._predict import Prediction, build_prediction, prediction_stats, residual_field
from ._settings import CompressionSettings
from ._vqcodec import (
    Progress,
    TiledField,
    TrainResult,
    build_source,
    encode_all,
    estimate_shear,
    shear_shifts,
    train_codebooks,
)


@dataclass
class CompressResult:
    """What a compression produced and what it cost."""

    source: VQSource
    path: Path
    file_bytes: int
    raw_bytes: int
    settings: CompressionSettings
    times_s: dict[str, float] = field(default_factory=dict)
    n_train: int = 0
    mse: float = math.nan
    notes: list[str] = field(default_factory=list)  # what a target search has to say

    @property
    def psnr_db(self) -> float:
        return psnr_from_mse(self.mse)

    @property
    def ratio(self) -> float:
        return self.raw_bytes / self.file_bytes

    @property
    def bits_per_sample(self) -> float:
        """File bits per RGB sample (the paper's bits/pixel)."""
        return 8.0 * self.file_bytes / (self.raw_bytes / 3)


def raw_bytes(lf: LightField | VQSource) -> int:
    return 3 * int(sum(int(np.prod(s.shape)) for s in lf.slabs))


def fit_tile(tile: Tile, lf: LightField) -> Tile:
    """``tile`` cut to the smallest slab's grid along each axis: a tile taller or wider
    than the grid would be padding by edge replication (a 1 x N grid with 2-view-tall
    tiles codes every view twice), so a slab of 1 x 17 views codes (1, U, T, S) tiles."""
    dims = np.min([s.shape for s in lf.slabs], axis=0)
    V, U, T, S = (int(min(t, d)) for t, d in zip(tile, dims, strict=True))
    return (V, U, T, S)


def _shifts(lf: LightField, settings: CompressionSettings) -> tuple[list[Any], list[Any]]:
    rows, cols = [], []
    for k, slab in enumerate(lf.slabs):
        nv, nu = slab.shape[:2]
        if settings.shear is None:
            d = 0.0
        elif settings.shear == "auto":
            d = estimate_shear(lf.samples[k])
        else:
            d = float(settings.shear)
        rows.append(shear_shifts(d, nv))
        cols.append(shear_shifts(d, nu))
    return rows, cols


def compress_lightfield(
    lf: LightField,
    out: str | Path,
    settings: CompressionSettings | None = None,
    scheduler: str | Any | None = None,
    progress: Progress | None = None,
    measure: bool = True,
) -> CompressResult:
    """Train, encode and write ``lf`` as ``out`` (.lfz). Deterministic in ``settings``.

    With ``measure`` the PSNR against ``lf`` is computed (full decode) and recorded in the
    file's header ``stats``.

    ``scheduler``: None (in-process), a dask.distributed ``Client`` or its address; the
    file is byte-identical either way.
    """
    s = settings or CompressionSettings()
    prep = prepare(lf, s, progress)
    tr = train(prep, s, progress)
    t1 = time.perf_counter()
    indices = (warp_indices(prep) if s.mode == "warp" else
               encode_all(prep.tf, tr.codebooks, s, scheduler, progress, tr.code_bits))
    return finish(prep, s, tr, indices, out, measure,
                  {"train": tr.train_s, "encode": time.perf_counter() - t1})


@dataclass
class Prepared:
    """What a compression builds before training: the prediction (predictive modes; it
    depends only on the reference and block settings) and the tiles of what is coded."""

    lf: LightField
    tf: TiledField
    pred: Prediction | None
    times_s: dict[str, float]


def prepare(lf: LightField, s: CompressionSettings, progress: Progress | None = None,
            pred: Prediction | None = None) -> Prepared:
    """The prediction (``pred``, when given, is reused: it must come from
    :func:`build_prediction` with the same reference and block settings) and the tiling."""
    t0 = time.perf_counter()
    coded = lf
    if s.predicts:
        if pred is None:
            if progress:
                progress("predict", 0, 1)
            pred = build_prediction(lf, s)
            if progress:
                progress("predict", 1, 1)
        coded = residual_field(lf, pred)
    t_pred = time.perf_counter() - t0 if pred is not None else 0.0
    shift_row, shift_col = _shifts(coded, s)
    tf = TiledField(coded, fit_tile(s.tile, lf), shift_row, shift_col)
    return Prepared(lf, tf, pred, {"predict": t_pred, "shear": time.perf_counter() - t0 - t_pred})


def train(prep: Prepared, s: CompressionSettings, progress: Progress | None = None
          ) -> TrainResult:
    """The codebooks of every stage (``warp``: one all-zero codeword, which fetches skip)."""
    if s.mode == "warp":
        return TrainResult([np.zeros((1, int(np.prod(prep.tf.tile)), 3), np.int16)], 0.0, 0)
    return train_codebooks(prep.tf, s, progress)


def warp_indices(prep: Prepared) -> list[list[Any]]:
    """``warp``'s one stage: index 0 (the zero codeword) everywhere."""
    return [[np.zeros(prep.tf.grids[k], np.uint16) for k in range(len(prep.lf.slabs))]]


def finish(prep: Prepared, s: CompressionSettings, tr: TrainResult, indices: list[list[Any]],
           out: str | Path, measure: bool = True, times_s: dict[str, float] | None = None,
           ) -> CompressResult:
    """Assemble the source from trained codebooks and indices, measure it (``measure``)
    and write ``out``: the same bytes for the same settings, indices and data."""
    t2 = time.perf_counter()
    lf, tf, pred = prep.lf, prep.tf, prep.pred
    s = s.with_(tile=tf.tile)  # the header records the tile coded (see fit_tile)
    meta = dict(lf.metadata)
    source = build_source(tf, tr.codebooks, indices, meta,
                          prediction=pred.view if pred is not None else None)
    m = mse(lf, source) if measure else math.nan
    # only deterministic figures go into the file (same settings + data -> same bytes)
    stats: dict[str, Any] = {"psnr_db": psnr_from_mse(m) if measure else None,
                             "mse": m if measure else None, "n_train": tr.n_train}
    if pred is not None:
        stats.update(prediction_stats(pred))
    size = save_lfz(source, out, s.to_dict(), s.entropy, s.level, byte_planes=False,
                    index_order=(2, 0, 3, 1) if s.ordered else (0, 1, 2, 3), stats=stats,
                    ref_blobs=pred.blobs if pred is not None else None,
                    depth=getattr(lf, "depth", None))
    if getattr(lf, "depth", None) is not None:  # the returned source carries it as read_lfz's
        object.__setattr__(source, "depth", lf.depth)
    times = {**prep.times_s, "train": 0.0, "encode": 0.0, **(times_s or {}),
             "write": time.perf_counter() - t2}
    times["total"] = sum(times.values())
    return CompressResult(source, Path(out), size, raw_bytes(lf), s, times, tr.n_train, m)


def load_lfz(path: str | Path) -> VQSource:
    """Stage 1 of decompression: read and entropy-decode; the result renders directly."""
    return read_lfz(path)[0]


def lfz_settings(path: str | Path) -> CompressionSettings:
    return CompressionSettings.from_dict(read_lfz(path)[1].settings)


def mse(lf: LightField, source: VQSource | LightField) -> float:
    """Mean squared error over all RGB sample values of all slabs."""
    sse, n = 0.0, 0
    for k in range(len(lf.slabs)):
        a = np.asarray(lf.samples[k])[..., :3]
        if isinstance(source, VQSource):
            b = unpack_rgb(source.decode_slab_packed(k))
        else:
            b = np.asarray(source.samples[k])[..., :3]
        for iv in range(a.shape[0]):  # per uv row: bounded memory, int64 sums
            d = (a[iv].astype(np.int64) - b[iv].astype(np.int64)).ravel()
            sse += float(np.dot(d, d))
            n += d.size
    return sse / n


def psnr_from_mse(m: float) -> float:
    if math.isnan(m):
        return math.nan
    return math.inf if m == 0 else 10.0 * math.log10(255.0**2 / m)


def psnr(lf: LightField, source: VQSource | LightField) -> float:
    """PSNR (dB) of ``source`` against ``lf``: ``10 log10(255^2 / MSE)`` (Table III)."""
    return psnr_from_mse(mse(lf, source))


def decompress(path: str | Path) -> LightField:
    """Both stages: the full light field (every sample dequantised), with its depth
    channel when the file carries one."""
    source = load_lfz(path)
    lf = source.to_lightfield()
    lf.depth = getattr(source, "depth", None)
    return lf


# -- --target-ratio -----------------------------------------------------------------------------
def candidate_settings(base: CompressionSettings) -> list[CompressionSettings]:
    """The ladder ``--target-ratio`` searches: ordered single-stage VQ on 4D (2x2x2x2) and
    2D (1x1x2x2) tiles over codebook sizes, two-stage residual VQ, and predictive VQ and
    warp (prediction only) with sparse (every 8th view) and dense (every 4th) references
    (the best measured rate-distortion; see benchmarks/compression.py)."""
    out = [base.with_(mode="ordered", tile=(2, 2, 2, 2), codebook=k)
           for k in (256, 1024, 4096, 16384)]
    out += [base.with_(mode="ordered", tile=(1, 1, 2, 2), codebook=k) for k in (1024, 4096)]
    out += [base.with_(mode="residual", tile=(2, 2, 2, 2), codebook=k1, codebook2=k2)
            for k1, k2 in ((256, 16), (1024, 64), (4096, 256))]
    # predictive candidates always use PPMd: context modelling shrinks their index arrays
    # by ~15 % against zstd at the same PSNR (benchmarks/compression.py)
    pred = base.with_(mode="predictive", shear=None, pred_block=4, pred_block_uv=4,
                      entropy="ppmd")
    out += [pred.with_(tile=(4, 4, 2, 2), codebook=k, ref_spacing=8, ref_quality=95)
            for k in (256, 1024)]
    out += [pred.with_(tile=(2, 2, 2, 2), codebook=k, ref_spacing=4, ref_quality=90)
            for k in (256, 1024)]
    # dense references with a short disparity range: on small baselines the same quality,
    # and a decoder-side warped prediction small enough to hold (several times faster)
    out += [pred.with_(tile=(2, 2, 2, 2), codebook=k, ref_spacing=4, ref_quality=90,
                       max_disparity=2.0) for k in (256, 1024)]
    out += [pred.with_(mode="warp", codebook=1, ref_spacing=sp, ref_quality=q)
            for sp, q in ((8, 95), (4, 90))]
    return out


class TargetError(LightslabError, ValueError):
    """A compression target (ratio, PSNR, time budget) that cannot be met."""


class RatioError(TargetError):
    """A ``target_ratio`` no setting can reach."""


def max_ratio(lf: LightField | VQSource) -> float:
    """An upper bound on the ratio any ``.lfz`` file of ``lf`` can reach, computed without
    compressing: every file holds its fixed preamble and, in its header, each slab's
    geometry (``LightSlab.to_dict``, as compact JSON), so it is never smaller than those."""
    geometry = json.dumps([s.to_dict() for s in lf.slabs], separators=(",", ":"))
    return raw_bytes(lf) / (_PRE.size + len(geometry.encode()))

