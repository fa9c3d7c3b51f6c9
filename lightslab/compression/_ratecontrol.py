"""Rate control: the best file at a target ratio, or the smallest at a target PSNR.

``compress_to_target`` searches the way video encoders do multi-pass rate control:

1. *scout*: each structure of a short list (:func:`structures`: mode, tile, codebook size,
   reference spacing and quality) is compressed once at ``rd_lambda = 0``;
2. *land*: the structures, best predicted first, are moved onto the target along their
   continuous knob (``rd_lambda`` for the VQ modes: the ratio rises and the PSNR falls
   with it; ``ref_quality`` for ``warp``, which has no residual to trade) by a secant
   search on log ratio (or PSNR) inside a bracket, until a file lands in
   ``[R, (1 + RATIO_TOLERANCE) R]`` (or ``[P, P + PSNR_TOLERANCE_DB]``);
3. *refine*: around the best landed structure, its neighbours in codebook size (/4, x4,
   /2, x2) and reference quality (+-5) are landed in turn, a better one becoming the
   centre, while time is left.

Nothing that does not depend on ``rd_lambda`` is computed twice: predictions are kept per
reference setting, codebooks per structure, and for ``rd_lambda > 0`` the
:data:`~._vqcodec.RD_CANDIDATES` nearest codewords of every tile (with their distances)
are searched once per structure, so another lambda costs one argmin over them, the
entropy coding and the PSNR measurement (exact, a full decode). The file chosen has
the same bytes as :func:`~._api.compress_lightfield` gives for its settings.

Deterministic: the order of the candidates depends only on measured sizes and PSNRs, so
the same inputs give the same trials and bytes, unless the time budget runs out (then the
search stops early, the choice may differ, and the result's ``notes`` say so).
"""

from __future__ import annotations

import math
import shutil
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from lightslab.lightfield import LightField

from ._api import (
    CompressResult,
    Prepared,
    RatioError,
    TargetError,
    finish,
    max_ratio,
    prepare,
    raw_bytes,
    train,
    warp_indices,
)
from ._predict import Prediction, ref_positions
from ._ratesteps import (
    BIGGER_CODEBOOK_MAX,
    Point,
    Target,
    Trial,
    neighbours,
    next_lambda,
    next_quality,
)
from ._settings import CompressionSettings
from ._vqcodec import RD_CANDIDATES, Progress, TrainResult, _faiss, encode_all

#: ``--budget-s`` by default: the whole search, seconds (Lego's 17 x 17 views land in 2-4 min).
DEFAULT_BUDGET_S = 300.0
#: A ratio target lands in ``[R, (1 + RATIO_TOLERANCE) R]``.
RATIO_TOLERANCE = 0.05
#: A PSNR target lands in ``[P, P + PSNR_TOLERANCE_DB]``.
PSNR_TOLERANCE_DB = 0.1
#: Encodings per landing (the scout included).
MAX_LAND_STEPS = 8
#: Typical slope of PSNR against log2 ratio (dB per doubling), to rank the scouts.
SLOPE_DB_PER_DOUBLING = 3.0
#: A structure is not landed when predicted this much worse than the best landed.
RANK_MARGIN_DB = 1.0



def structures(base: CompressionSettings, fallback: bool = False) -> list[CompressionSettings]:
    """What the search scouts, in order: predictive VQ with dense references (every 4th
    view, a short disparity range) and with sparse ones (every 8th view, big residual
    tiles), ordered VQ on 4D (2x2x2x2) and 2D (1x1x2x2) tiles, and two-stage residual VQ;
    ``fallback`` (scouted only when none of those reaches the target): ``warp`` with dense
    and sparse references. All entropy-coded with PPMd (context modelling shrinks index
    arrays by ~15 % against zstd); the rest (training, seed, search) from ``base``."""
    b = base.with_(entropy="ppmd", rd_lambda=0.0, shear=None, phase_step=None)
    pred = b.with_(mode="predictive", pred_block=4, pred_block_uv=4)
    if fallback:
        warp = pred.with_(mode="warp", codebook=1)
        return [warp.with_(ref_spacing=4, ref_quality=90), warp.with_(ref_spacing=8,
                                                                      ref_quality=95)]
    return [
        pred.with_(tile=(2, 2, 2, 2), codebook=1024, ref_spacing=4, ref_quality=90,
                   max_disparity=2.0),
        pred.with_(tile=(4, 4, 2, 2), codebook=256, ref_spacing=8, ref_quality=95),
        b.with_(mode="ordered", tile=(2, 2, 2, 2), codebook=1024),
        b.with_(mode="ordered", tile=(1, 1, 2, 2), codebook=1024),
        b.with_(mode="residual", tile=(2, 2, 2, 2), codebook=1024, codebook2=64),
    ]


def settings_label(s: CompressionSettings) -> str:
    """``predictive 2x2x2x2 k=1024 refs/4 q90 rd 120``: one line for messages."""
    V, U, T, S = s.tile
    k = "no residual" if s.mode == "warp" else f"k={s.codebook}" + (
        f"+{s.codebook2}" if s.mode == "residual" else "")
    extra = f" refs/{s.ref_spacing} q{s.ref_quality}" if s.predicts else ""
    extra += f" rd {s.rd_lambda:.4g}" if s.rd_lambda else ""
    return f"{s.mode} {U}x{V}x{T}x{S} {k}{extra}"


# -- one structure: everything but the knob computed once --------------------------------------
@dataclass
class _Built:
    prep: Prepared
    tr: TrainResult
    build_s: float
    rd: list[tuple[NDArray[np.float32], NDArray[np.int64]]] | None = None  # per chunk


def _pred_key(s: CompressionSettings) -> tuple[Any, ...]:
    return (s.ref_spacing, s.ref_quality, s.pred_block, s.pred_block_uv, s.max_disparity,
            s.phase, s.n_disp)


def _train_key(s: CompressionSettings) -> CompressionSettings:
    # a residual stage trains on what rate-aware coding of the first left: keyed by lambda
    return s if s.mode == "residual" else s.with_(rd_lambda=0.0)


def _rd_candidates(b: _Built, s: CompressionSettings) -> list[tuple[Any, Any]]:
    """Per encoding chunk (as :func:`~._vqcodec.encode_all` cuts them): the
    ``RD_CANDIDATES`` nearest codewords of each tile and their squared distances, exactly
    as :func:`~._vqcodec.rd_select` searches them."""
    faiss = _faiss()
    cb = np.ascontiguousarray(b.tr.codebooks[0].reshape(b.tr.codebooks[0].shape[0], -1),
                              dtype=np.float32)
    m = min(RD_CANDIDATES, cb.shape[0])
    index = faiss.IndexFlatL2(cb.shape[1])
    index.add(cb)
    out = []
    for k, vt0, vt1 in b.prep.tf.chunks(s.chunk_tiles):
        x = b.prep.tf.tiles(k, vt0, vt1)
        q = np.ascontiguousarray(x.reshape(x.shape[0], -1), dtype=np.float32)
        dist, ids = index.search(q, m)
        out.append((dist, ids))
    return out


def _rd_indices(b: _Built, s: CompressionSettings) -> list[list[Any]]:
    """:func:`~._vqcodec.encode_all`'s single-stage result for ``s.rd_lambda > 0``, from
    the cached candidates: the same float32 cost and the same first minimum."""
    assert b.rd is not None
    bits = b.tr.code_bits[0]
    lam = np.float32(s.rd_lambda)
    chunks = b.prep.tf.chunks(s.chunk_tiles)
    per_slab: dict[int, list[NDArray[np.uint16]]] = {}
    for (k, _, _), (dist, ids) in zip(chunks, b.rd, strict=True):
        cost = dist + lam * bits[np.maximum(ids, 0)]
        cost[ids < 0] = np.inf
        pick = np.argmin(cost, axis=1)
        per_slab.setdefault(k, []).append(ids[np.arange(len(ids)), pick].astype(np.uint16))
    tf = b.prep.tf
    return [[np.concatenate(per_slab[k]).reshape(tf.grids[k]) for k in range(len(tf.grids))]]


# -- the search --------------------------------------------------------------------------------
@dataclass
class _Search:
    lf: LightField
    target: Target
    value: float
    deadline: float
    tmp: Path
    scheduler: Any = None
    progress: Progress | None = None
    on_trial: Callable[[Trial], None] | None = None
    t_start: float = field(default_factory=time.perf_counter)
    budget_s: float = DEFAULT_BUDGET_S
    preds: dict[tuple[Any, ...], Prediction] = field(default_factory=dict)
    built: dict[CompressionSettings, _Built] = field(default_factory=dict)
    done: dict[CompressionSettings, Trial] = field(default_factory=dict)
    trials: list[Trial] = field(default_factory=list)
    best: tuple[Trial, Path, CompressResult] | None = None
    budget_hit: bool = False
    eval_s: list[float] = field(default_factory=list)  # encode, write and measure
    build_s: list[float] = field(default_factory=list)  # predict, tile and train
    rd_s: list[float] = field(default_factory=list)  # rd candidate searches

    # window of the target figure f
    @property
    def window(self) -> tuple[float, float]:
        if self.target == "ratio":
            return math.log(self.value), math.log(self.value * (1 + RATIO_TOLERANCE))
        return -(self.value + PSNR_TOLERANCE_DB), -self.value

    def figure(self, t: Trial) -> float:
        return math.log(t.ratio) if self.target == "ratio" else -t.psnr_db

    def eligible(self, t: Trial) -> bool:
        return t.ratio >= self.value if self.target == "ratio" else t.psnr_db >= self.value

    def score(self, t: Trial) -> tuple[float, float]:
        """Higher is better among eligible trials: PSNR (then ratio) or ratio (then PSNR)."""
        return (t.psnr_db, t.ratio) if self.target == "ratio" else (t.ratio, t.psnr_db)

    def time_left(self, need_build: bool, need_rd: bool) -> bool:
        """Whether one more encoding (after a build, ``need_build``, and a search of rd
        candidates, ``need_rd``) fits the budget, by the means of those measured so far
        (an rd search not yet measured counts as one encoding); the first always runs."""
        if not self.trials:
            return True
        enc = float(np.mean(self.eval_s[-4:])) if self.eval_s else 0.0
        est = enc + (float(np.mean(self.build_s)) if need_build and self.build_s else 0.0)
        if need_rd:
            est += float(np.mean(self.rd_s)) if self.rd_s else enc
        if time.perf_counter() + est > self.deadline:
            self.budget_hit = True
            return False
        return True

    def _build(self, s: CompressionSettings) -> _Built:
        key = _train_key(s)
        if key in self.built:
            return self.built[key]
        t0 = time.perf_counter()
        pred = self.preds.get(_pred_key(s)) if s.predicts else None
        prep = prepare(self.lf, s, self.progress, pred)
        if prep.pred is not None and _pred_key(s) not in self.preds:
            if len(self.preds) >= 3:  # each holds an int16 copy of the field
                self.preds.pop(next(iter(self.preds)))
            self.preds[_pred_key(s)] = prep.pred
        tr = train(prep, s, self.progress)
        b = _Built(prep, tr, time.perf_counter() - t0)
        self.build_s.append(b.build_s)
        if len(self.built) >= 2:  # tiles, codebooks and rd candidates of two structures
            self.built.pop(next(iter(self.built)))
        self.built[key] = b
        return b

    def evaluate(self, s: CompressionSettings, stage: str) -> Trial | None:
        """Encode, write and measure ``s`` (once per settings); None when out of time."""
        if s in self.done:
            return self.done[s]
        cached = self.built.get(_train_key(s))
        rd = s.rd_lambda > 0 and s.mode not in ("residual", "warp")
        if not self.time_left(cached is None, rd and (cached is None or cached.rd is None)):
            return None
        t0 = time.perf_counter()
        fresh = cached is None or (rd and cached.rd is None)
        b = self._build(s)
        if rd and b.rd is None:  # a once-per-structure cost, budgeted as a build
            t_rd = time.perf_counter()
            b.rd = _rd_candidates(b, s)
            self.rd_s.append(time.perf_counter() - t_rd)
        t1 = time.perf_counter()
        if s.mode == "warp":
            indices = warp_indices(b.prep)
        elif rd:
            indices = _rd_indices(b, s)
        else:
            indices = encode_all(b.prep.tf, b.tr.codebooks, s, self.scheduler, self.progress,
                                 b.tr.code_bits)
        path = self.tmp / f"t{len(self.trials)}.lfz"
        res = finish(b.prep, s, b.tr, indices, path, True,
                     {"train": b.tr.train_s, "encode": time.perf_counter() - t1})
        dt = time.perf_counter() - t0
        self.eval_s.append(time.perf_counter() - t1)
        t = Trial(s, res.ratio, res.psnr_db, dt if fresh else time.perf_counter() - t1,
                  res.file_bytes, stage)
        self.done[s] = t
        self.trials.append(t)
        if self.eligible(t) and (self.best is None or self.score(t) > self.score(self.best[0])):
            if self.best is not None:
                self.best[1].unlink(missing_ok=True)
            self.best = (t, path, res)
        else:
            path.unlink(missing_ok=True)
        if self.on_trial:
            self.on_trial(t)
        if self.progress:
            self.progress("search (s)", min(int(time.perf_counter() - self.t_start),
                                            int(self.budget_s)), int(self.budget_s))
        return t

    # -- landing one structure on the target --------------------------------------------------
    def land(self, s0: CompressionSettings, stage: str,
             chain: frozenset[int] = frozenset()) -> Trial | None:
        """Move ``s0`` along its knob until a file lands in the target window (or the
        bracket closes, the knob ends, or time runs out); the last trial."""
        warp = s0.mode == "warp"
        t = self.evaluate(s0, stage)
        if t is None:
            return None
        a, b = self.window
        bigger = s0.codebook * 4
        if not warp and self.figure(t) > b and bigger <= BIGGER_CODEBOOK_MAX and (
                bigger not in chain):
            # even lambda 0 gives too few bits: the same structure with 4x the codewords
            return self.land(s0.with_(codebook=bigger), stage, chain | {s0.codebook})
        u0 = -float(s0.ref_quality) if warp else s0.rd_lambda
        pts = [Point(u0, self.figure(t), t)]
        c = 0.5 * (a + b)
        for _ in range(MAX_LAND_STEPS - 1):
            if any(a <= p.f <= b for p in pts):
                break
            below = sorted((p for p in pts if p.f < a), key=lambda p: p.u)
            above = sorted((p for p in pts if p.f > b), key=lambda p: p.u)
            lo = below[-1] if below else None
            hi = above[0] if above else None
            u = (next_quality(lo, hi, c) if warp else
                 next_lambda(lo, hi, c, below, self.target, self.value, pts[0]))
            if u is None:
                break
            s = s0.with_(ref_quality=int(-u)) if warp else s0.with_(rd_lambda=float(u))
            t = self.evaluate(s, stage)
            if t is None:
                return None
            pts.append(Point(u, self.figure(t), t))
        smaller = s0.codebook // 4
        if not warp and all(p.f < a for p in pts) and smaller >= 16 and smaller not in chain:
            # lambda saturated short of the target: a quarter of the codewords
            return self.land(s0.with_(codebook=smaller), stage, chain | {s0.codebook})
        return t

    def base_of(self, t: Trial) -> CompressionSettings:
        return t.settings.with_(rd_lambda=0.0)

    def predicted(self, t: Trial) -> float:
        """The scout's figure moved to the target along the typical slope (PSNR at the
        ratio, or log2 ratio at the PSNR); what ranks the structures for landing."""
        if self.target == "ratio":
            gap = max(0.0, math.log2(self.value / t.ratio))
            return t.psnr_db - SLOPE_DB_PER_DOUBLING * gap if t.ratio >= 1 else -math.inf
        if t.psnr_db < self.value:  # 1 dB per halving, from 4x the codewords
            return math.log2(t.ratio) - (self.value - t.psnr_db)
        return math.log2(t.ratio) + (t.psnr_db - self.value) / SLOPE_DB_PER_DOUBLING

    def run(self, base: CompressionSettings, candidates: list[CompressionSettings],
            fallback: bool) -> None:
        """Scout each structure in turn and land at once each one predicted no worse than
        the best landed so far (so a landed file exists early, whatever the budget), then
        the fallback structures when none reached the target, then refine."""
        self.scout_and_land(candidates, "land")
        if self.best is None and fallback and not self.budget_hit:
            self.scout_and_land(structures(base, fallback=True), "fallback")
        self.refine()

    def worth_landing(self, t: Trial) -> bool:
        p = self.predicted(t)
        if p == -math.inf:
            return False
        if self.best is None:
            return True
        if self.target == "ratio":
            return p >= self.best[0].psnr_db - RANK_MARGIN_DB
        return p >= math.log2(self.best[0].ratio) - RANK_MARGIN_DB / SLOPE_DB_PER_DOUBLING

    def scout_and_land(self, cands: list[CompressionSettings], stage: str) -> None:
        for s in cands:
            t = self.evaluate(s, "scout" if stage == "land" else stage)
            if t is None:
                return
            if self.worth_landing(t) and self.land(s, stage) is None:
                return

    def refine(self) -> None:
        """Coordinate search around the best structure (or, with none eligible, the trial
        nearest the target), each neighbour landed (:func:`_neighbours`); a better one
        becomes the centre."""
        seen: set[CompressionSettings] = {self.base_of(t) for t in self.trials}
        while not self.budget_hit:
            if self.best is not None:
                centre = self.base_of(self.best[0])
            elif self.trials:
                near = max(self.trials, key=self.figure if self.target == "ratio"
                           else lambda t: -self.figure(t))
                centre = self.base_of(near)
            else:
                return
            before = self.best[0] if self.best else None
            shed = self.best is not None and self.best[0].settings.rd_lambda > 0
            for s in neighbours(centre, shed):
                if s in seen:
                    continue
                seen.add(s)
                if self.land(s, "refine") is None:
                    return
                if self.best is not None and self.best[0] is not before:
                    break  # a new centre: its neighbours next
            else:
                return


#: Each of :func:`structures`' (ratio, PSNR dB) at rd_lambda 0 on Lego Knights (17 x 17
#: views): a prior for the order of scouting on dense grids, nothing else.
_NOMINAL = ((32.0, 35.5), (100.0, 32.0), (70.0, 30.4), (22.0, 33.0), (38.0, 32.5))


def _prior(nominal: tuple[float, float], target: Target, value: float) -> float:
    """The figure a structure's nominal point suggests at the target (PSNR at the ratio,
    or log2 ratio at the PSNR): ``SLOPE_DB_PER_DOUBLING`` lost per doubling of the ratio,
    only 1 dB won per halving (that takes a bigger codebook)."""
    r, p = nominal
    if target == "ratio":
        d = math.log2(value / r)
        return p - (SLOPE_DB_PER_DOUBLING * d if d > 0 else d)
    return math.log2(r) + ((p - value) / SLOPE_DB_PER_DOUBLING if p >= value else p - value)


def _ordered_structures(lf: LightField, base: CompressionSettings, target: Target,
                        value: float) -> list[CompressionSettings]:
    """:func:`structures` that fit ``lf`` (reference count), in the order to scout: on
    dense grids best prior first (:data:`_NOMINAL`), 2D tiles left out (4x the tiles to
    encode, and worse than 4D ones where views are alike); where most slabs have fewer
    than 8 views along both axes (views far apart predict poorly), plain VQ first, 2D tiles
    leading."""
    pairs = [(_fit_codebook(lf, s), n) for s, n in zip(structures(base), _NOMINAL, strict=True)
             if not s.predicts or _check_refs(lf, s)]
    if sum(max(sl.shape[:2]) < 8 for sl in lf.slabs) * 2 > len(lf.slabs):
        out = [s for s, _ in pairs]
        out.sort(key=lambda s: (s.predicts, s.tile != (1, 1, 2, 2)))
        return out
    pairs = [(s, n) for s, n in pairs if s.tile != (1, 1, 2, 2)]
    pairs.sort(key=lambda sn: -_prior(sn[1], target, value))  # stable: ties keep the list
    return [s for s, _ in pairs]


def _fit_codebook(lf: LightField, s: CompressionSettings) -> CompressionSettings:
    """``s`` with its codebooks cut (by powers of 4) to at most one codeword per 64 tiles:
    on small fields a big codebook would outweigh the indices it saves."""
    n_tiles = sum(int(np.prod(sl.shape)) for sl in lf.slabs) / int(np.prod(s.tile))
    k, k2 = s.codebook, s.codebook2
    while k > 16 and k * 64 > n_tiles:
        k, k2 = k // 4, max(4, k2 // 4)
    return s.with_(codebook=k, codebook2=k2)


def _check_refs(lf: LightField, s: CompressionSettings) -> bool:
    from lightslab.lightfield.sources import MAX_REFS

    return all(len(ref_positions(sl.shape[0], s.ref_spacing)) *
               len(ref_positions(sl.shape[1], s.ref_spacing)) <= MAX_REFS - 1
               for sl in lf.slabs)


def compress_to_target(
    lf: LightField,
    out: str | Path,
    *,
    ratio: float | None = None,
    psnr_db: float | None = None,
    base: CompressionSettings | None = None,
    budget_s: float = DEFAULT_BUDGET_S,
    scheduler: str | Any | None = None,
    progress: Progress | None = None,
    candidates: list[CompressionSettings] | None = None,
    on_trial: Callable[[Trial], None] | None = None,
) -> tuple[CompressResult, list[Trial]]:
    """Write ``out`` at a target: ``ratio`` (the best PSNR among files reaching ``ratio``:1,
    searched to land in ``[R, 1.05 R]``) or ``psnr_db`` (the smallest file at that PSNR or
    better, landing in ``[P, P + 0.1 dB]``); exactly one of them.

    ``base`` gives what the structures do not set (training fraction, k-means iterations,
    seed, search); ``candidates`` replaces the scouted structures (:func:`structures`).
    ``budget_s`` bounds the search (seconds; the first encoding always runs); when it runs
    out the result's ``notes`` say so. ``on_trial`` is called after each encoding.

    Returns the chosen file's result (``times_s["search"]``: the whole search) and every
    trial, the chosen one marked. Raises :class:`~._api.RatioError` (a ratio above
    :func:`~._api.max_ratio`, refused before any training, or one no candidate reaches)
    or :class:`~._api.TargetError` (a PSNR none reaches), naming the best reached.
    """
    if (ratio is None) == (psnr_db is None):
        raise TargetError("give exactly one target: a ratio or a PSNR")
    if not budget_s > 0:
        raise TargetError(f"budget_s must be > 0 s, got {budget_s:g}")
    if ratio is not None:
        if not ratio > 1.0:
            raise RatioError(f"target ratio must exceed 1 (raw bytes / file bytes), got {ratio:g}")
        bound = max_ratio(lf)
        if ratio > bound:  # refused before any training
            raise RatioError(f"no setting reaches {ratio:g}:1: a .lfz file of this light "
                             f"field ({raw_bytes(lf) / 1e6:.1f} MB raw) holds at least its "
                             f"header, so it reaches at most {bound:.0f}:1")
    elif not (psnr_db is not None and math.isfinite(psnr_db) and psnr_db > 0):
        raise TargetError(f"target PSNR must be a positive number of dB, got {psnr_db}")
    b = base or CompressionSettings()
    fallback = candidates is None
    target: Target = "ratio" if ratio is not None else "psnr"
    value = float(ratio if ratio is not None else psnr_db)  # type: ignore[arg-type]
    cands = (list(candidates) if candidates is not None
             else _ordered_structures(lf, b, target, value))
    t_start = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="lightslab-rate-") as tmp:
        search = _Search(lf, target, value, t_start + budget_s, Path(tmp), scheduler, progress, on_trial,
                         t_start, budget_s)
        search.run(b, cands, fallback)
        total = time.perf_counter() - t_start
        if search.best is None:
            raise _miss(search, total)
        chosen, path, res = search.best
        shutil.copyfile(path, out)  # the same bytes as compress_lightfield's
    res.path = Path(out)
    res.times_s["search"] = total
    if search.budget_hit:
        res.notes.append(f"the time budget ({budget_s:g} s) ran out after "
                         f"{len(search.trials)} trials: a larger budget may choose otherwise")
    if search.target == "ratio" and chosen.ratio > search.value * (1 + RATIO_TOLERANCE):
        res.notes.append(f"no trial landed within {100 * RATIO_TOLERANCE:g} % above "
                         f"{search.value:g}:1; the best reaching it is at {chosen.ratio:.1f}:1")
    if search.target == "psnr" and chosen.psnr_db > search.value + PSNR_TOLERANCE_DB:
        res.notes.append(f"no trial landed within {PSNR_TOLERANCE_DB:g} dB above "
                         f"{search.value:g} dB; the smallest reaching it is at "
                         f"{chosen.psnr_db:.2f} dB")
    trials = [Trial(t.settings, t.ratio, t.psnr_db, t.time_s, t.file_bytes, t.stage,
                    t is chosen) for t in search.trials]
    return res, trials


def _miss(search: _Search, total: float) -> TargetError:
    budget = (f"; the time budget ran out after {len(search.trials)} trials ({total:.0f} s)"
              if search.budget_hit else "")
    if not search.trials:
        return TargetError(f"no trial fitted the time budget{budget}")
    if search.target == "ratio":
        top = max(search.trials, key=lambda t: t.ratio)
        return RatioError(f"no mode reaches {search.value:g}:1 (the smallest file gave "
                          f"{top.ratio:.1f}:1 at {top.psnr_db:.2f} dB, "
                          f"{settings_label(top.settings)}){budget}")
    top = max(search.trials, key=lambda t: t.psnr_db)
    return TargetError(f"no mode reaches {search.value:g} dB (the best gave {top.psnr_db:.2f} "
                       f"dB at {top.ratio:.1f}:1, {settings_label(top.settings)}){budget}")


def compress_to_ratio(
    lf: LightField,
    out: str | Path,
    target_ratio: float,
    base: CompressionSettings | None = None,
    scheduler: str | Any | None = None,
    progress: Progress | None = None,
    candidates: list[CompressionSettings] | None = None,
    budget_s: float | None = None,
) -> tuple[CompressResult, list[dict[str, Any]]]:
    """:func:`compress_to_target` at ``ratio=target_ratio``, every trial as
    a dict (``settings`` as :meth:`CompressionSettings.to_dict`, ``ratio``, ``psnr_db``,
    ``time_s``, ``stage``, ``chosen``). Raises :class:`RatioError` when none reaches it."""
    res, trials = compress_to_target(
        lf, out, ratio=target_ratio, base=base, scheduler=scheduler, progress=progress,
        candidates=candidates, budget_s=DEFAULT_BUDGET_S if budget_s is None else budget_s)
    return res, [{"settings": t.settings.to_dict(), "ratio": t.ratio, "psnr_db": t.psnr_db,
                  "time_s": t.time_s, "stage": t.stage, "chosen": t.chosen} for t in trials]
