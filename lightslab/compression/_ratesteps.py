"""Rate control's steps along one knob: the trial record, and where the next encoding goes.

A search point is the knob ``u`` oriented so that the ratio rises with it (``rd_lambda``,
or ``-ref_quality`` for ``warp``) and the target figure ``f`` rising with ``u`` (log ratio,
or ``-PSNR``). The functions here only compute the next knob value from the points
measured so far; :mod:`._ratecontrol` encodes, measures and decides.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np

from ._settings import CompressionSettings

Target = Literal["ratio", "psnr"]

#: Largest ``rd_lambda`` tried (squared sample levels per bit).
LAMBDA_MAX = 1e6
#: Landing steps a structure whose lambda 0 overshoots up to 4x the codewords, and the
#: refinement goes, up to here (training 16384 codewords costs minutes and rarely pays).
BIGGER_CODEBOOK_MAX = 4096
#: Lambda is given up on (for a quarter of the codewords) when the secant asks for more
#: than this factor at once.
SATURATION_STEP = 8.0


@dataclass(frozen=True)
class Trial:
    """One encoded candidate: its settings, figures and the seconds it took (its share of
    prediction and training included when it was the first to need them)."""

    settings: CompressionSettings
    ratio: float
    psnr_db: float
    time_s: float
    file_bytes: int
    stage: str = "scout"  # scout, land, refine or fallback
    chosen: bool = False


@dataclass
class Point:
    u: float  # the knob, oriented so that the ratio rises with it
    f: float  # the target figure, rising with u: log ratio, or -PSNR
    trial: Trial


def neighbours(s: CompressionSettings, fewer_bits_first: bool) -> list[CompressionSettings]:
    """Codebook sizes /4 and x4, then /2 and x2 (the side with fewer bits first when the
    centre needed rd_lambda to shed bits), then reference quality +-5."""
    out = []
    if s.mode != "warp":
        for f in ((0.25, 4.0, 0.5, 2.0) if fewer_bits_first else (4.0, 0.25, 2.0, 0.5)):
            k = int(s.codebook * f)
            if 16 <= k <= BIGGER_CODEBOOK_MAX:
                out.append(s.with_(codebook=k))
    if s.predicts:
        for q in (s.ref_quality + 5, s.ref_quality - 5):
            if 50 <= q <= 100:
                out.append(s.with_(ref_quality=q))
    return out


def first_lambda(t0: Trial, target: Target, value: float) -> float:
    """A first rd_lambda from the scout: a multiple of its MSE (the distortion-rate slope
    of a quantiser at its operating point scales with its MSE), growing with the gap."""
    mse0 = 255.0**2 / 10 ** (t0.psnr_db / 10) if math.isfinite(t0.psnr_db) else 1.0
    # the gap to the target, in steps of 1.5x in ratio or 1.5 dB
    gap = (math.log(value / t0.ratio) / math.log(1.5) if target == "ratio"
           else (t0.psnr_db - value) / 1.5)
    return float(np.clip(10.0 * max(mse0, 0.5) * min(max(gap, 0.25), 4.0), 1e-3, LAMBDA_MAX))


def next_lambda(lo: Point | None, hi: Point | None, c: float, below: list[Point],
                 target: Target, value: float, first: Point) -> float | None:
    """The next rd_lambda: out from ``lo`` (secant on log lambda, x2..x16) until the target
    is bracketed, then a secant inside the bracket (linear in lambda from lambda 0,
    log-linear after), kept off its ends so it always shrinks."""
    if lo is None:
        return None  # even lambda 0 overshoots: only a bigger codebook can help
    if hi is None:
        if lo.u >= LAMBDA_MAX:
            return None
        if lo.u <= 0:
            return first_lambda(first.trial, target, value)
        step = 4.0
        pos = [p for p in below if p.u > 0]
        if len(pos) >= 2:
            if pos[-1].f <= pos[-2].f + 1e-4:
                return None  # saturated: every tile already takes its cheapest candidate
            slope = (pos[-1].f - pos[-2].f) / math.log(pos[-1].u / pos[-2].u)
            step = math.exp(min(5.0, (c - lo.f) / slope))
            if step > SATURATION_STEP:
                return None  # saturating: fewer codewords get there sooner
        return float(min(LAMBDA_MAX, lo.u * float(np.clip(step, 2.0, 16.0))))
    if hi.u <= lo.u * 1.02:
        return None  # the bracket closed on a step of the entropy coder
    w = (c - lo.f) / (hi.f - lo.f)
    w = float(np.clip(w, 0.1, 0.9))
    if lo.u <= 0:
        return hi.u * w
    return float(math.exp(math.log(lo.u) + w * (math.log(hi.u) - math.log(lo.u))))


def next_quality(lo: Point | None, hi: Point | None, c: float) -> float | None:
    """The next ``-ref_quality`` (warp: the ratio rises as the quality falls), integer."""
    if lo is None and hi is None:
        return None
    if hi is None:
        assert lo is not None
        u = min(-1.0, lo.u + 10.0)  # quality 10 lower
        return u if u > lo.u else None
    if lo is None:
        u = max(-100.0, hi.u - 5.0)
        return u if u < hi.u else None
    if hi.u - lo.u <= 1:
        return None
    w = float(np.clip((c - lo.f) / (hi.f - lo.f), 0.1, 0.9))
    u = float(round(lo.u + w * (hi.u - lo.u)))
    return float(min(max(u, lo.u + 1), hi.u - 1))
