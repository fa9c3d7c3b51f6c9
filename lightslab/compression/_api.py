"""Public compression API: ``compress_lightfield``, ``load_lfz``, ``psnr``, target ratios.

Conventions: the compression ratio counts raw bytes, 3 per RGB sample over all slabs,
divided by the ``.lfz`` file's size; PSNR is ``10 log10(255^2 / MSE)`` with the MSE over
every RGB sample value of every slab (Table III), against the samples that were compressed.
"""

from __future__ import annotations

import json
import math
import shutil
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from lightslab.lightfield import LightField, LightslabError, VQSource, unpack_rgb

from ._container import _PRE, read_lfz, save_lfz
from ._predict import build_prediction, prediction_stats, residual_field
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
    t0 = time.perf_counter()
    pred = None
    coded = lf
    if s.predicts:
        if progress:
            progress("predict", 0, 1)
        pred = build_prediction(lf, s)
        coded = residual_field(lf, pred)
        if progress:
            progress("predict", 1, 1)
    t_pred = time.perf_counter() - t0 if pred is not None else 0.0
    shift_row, shift_col = _shifts(coded, s)
    tf = TiledField(coded, s.tile, shift_row, shift_col)
    if s.mode == "warp":  # no residual: one all-zero codeword, which fetches skip
        tr = TrainResult([np.zeros((1, int(np.prod(s.tile)), 3), np.int16)], 0.0, 0)
        t1 = time.perf_counter()
        indices = [[np.zeros(tf.grids[k], np.uint16) for k in range(len(lf.slabs))]]
    else:
        tr = train_codebooks(tf, s, progress)
        t1 = time.perf_counter()
        indices = encode_all(tf, tr.codebooks, s, scheduler, progress, tr.code_bits)
    t2 = time.perf_counter()
    meta = dict(lf.metadata)
    source = build_source(tf, tr.codebooks, indices, meta,
                          prediction=pred.view if pred is not None else None)
    m = mse(lf, source) if measure else math.nan
    times = {"train": tr.train_s, "predict": t_pred, "shear": t1 - t0 - tr.train_s - t_pred,
             "encode": t2 - t1}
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
    t3 = time.perf_counter()
    return CompressResult(
        source, Path(out), size, raw_bytes(lf), s,
        {**times, "write": t3 - t2, "total": t3 - t0}, tr.n_train, m,
    )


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


def _sizes(s: CompressionSettings) -> tuple[int, ...]:
    return s.stage_codebooks


def _family(s: CompressionSettings) -> tuple[Any, ...]:
    d = s.to_dict()
    d.pop("codebook")
    d.pop("codebook2")
    return tuple(sorted((k, str(v)) for k, v in d.items()))


class RatioError(LightslabError, ValueError):
    """A ``target_ratio`` no setting can reach."""


def max_ratio(lf: LightField | VQSource) -> float:
    """An upper bound on the ratio any ``.lfz`` file of ``lf`` can reach, computed without
    compressing: every file holds its fixed preamble and, in its header, each slab's
    geometry (``LightSlab.to_dict``, as compact JSON), so it is never smaller than those."""
    geometry = json.dumps([s.to_dict() for s in lf.slabs], separators=(",", ":"))
    return raw_bytes(lf) / (_PRE.size + len(geometry.encode()))


def compress_to_ratio(
    lf: LightField,
    out: str | Path,
    target_ratio: float,
    base: CompressionSettings | None = None,
    scheduler: str | Any | None = None,
    progress: Progress | None = None,
    candidates: list[CompressionSettings] | None = None,
) -> tuple[CompressResult, list[dict[str, Any]]]:
    """Best PSNR among :func:`candidate_settings` whose file reaches ``target_ratio``:1.

    Candidates that differ only in codebook sizes form a family, tried from the smallest
    codebook up; once one misses the ratio its bigger siblings are skipped (a bigger
    codebook does not make a smaller file). Raises ValueError when none reaches the ratio.
    Returns the chosen result (written to ``out``) and every tried candidate's figures.
    """
    if not target_ratio > 1.0:
        raise RatioError(f"target ratio must exceed 1 (raw bytes / file bytes), got {target_ratio:g}")
    bound = max_ratio(lf)
    if target_ratio > bound:  # refused before any training
        raise RatioError(f"no setting reaches {target_ratio:g}:1: a .lfz file of this light "
                         f"field ({raw_bytes(lf) / 1e6:.1f} MB raw) holds at least its "
                         f"header, so it reaches at most {bound:.0f}:1")
    cands = candidates or candidate_settings(base or CompressionSettings())
    tried: list[dict[str, Any]] = []
    best: tuple[float, CompressResult] | None = None
    missed: dict[tuple[Any, ...], tuple[int, ...]] = {}  # family -> smallest sizes that missed
    with tempfile.TemporaryDirectory() as tmp:
        for i, s in enumerate(cands):
            family = _family(s)
            if family in missed and _sizes(s) > missed[family]:
                continue
            r = compress_lightfield(lf, Path(tmp) / f"c{i}.lfz", s, scheduler, progress)
            if r.ratio < target_ratio:
                missed[family] = min(missed.get(family, _sizes(s)), _sizes(s))
            p = r.psnr_db
            tried.append({"settings": s.to_dict(), "ratio": r.ratio, "psnr_db": p})
            if r.ratio >= target_ratio and (best is None or p > best[0]):
                best = (p, r)
        if best is None:
            top = max(t["ratio"] for t in tried) if tried else 0.0
            raise RatioError(
                f"no mode reaches {target_ratio}:1 (the smallest file gave {top:.1f}:1)")
        chosen = best[1]
        shutil.copyfile(chosen.path, out)  # the same bytes: compression is deterministic
    chosen.path = Path(out)
    return chosen, tried
