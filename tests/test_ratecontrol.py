"""Rate control (``compress_to_target``): landing on a ratio, the PSNR dual, reuse across
lambdas (the same bytes as a plain compression), budgets and errors. Small synthetic
fields, budgets of seconds."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from test_compression import FAST, make_slab, synthetic_lf

from lightslab.compression import (
    CompressionSettings,
    RatioError,
    TargetError,
    compress_lightfield,
    compress_to_ratio,
    compress_to_target,
    max_ratio,
    psnr,
)
from lightslab.compression import _ratecontrol as rc
from lightslab.compression import _ratesteps as steps
from lightslab.lightfield import LightField

# 2D tiles and 64 codewords: on the field below rd_lambda takes the ratio from ~40 to ~100
ORDERED = FAST.with_(mode="ordered", tile=(1, 1, 2, 2), codebook=64, niter=4)


def cartoon_lf(nv: int = 8, nu: int = 8, nt: int = 48, ns: int = 48, seed: int = 0
               ) -> LightField:
    """Flat discs (half a pixel of disparity per view) on a gradient, a little noise: many
    alike tiles, so entropy-constrained coding has rate to trade."""
    rng = np.random.default_rng(seed)
    r, c = np.mgrid[0:nt, 0:ns].astype(np.float64)
    discs = [(rng.uniform(0, nt), rng.uniform(0, ns), rng.uniform(4, 12),
              rng.integers(30, 225, 3)) for _ in range(8)]
    a = np.empty((nv, nu, nt, ns, 3), np.uint8)
    for iv in range(nv):
        for iu in range(nu):
            img = np.stack([60 + c, 80 + r, 120 + 0 * c], -1)
            for cy, cx, rad, col in discs:
                img[(r - cy - 0.5 * iv) ** 2 + (c - cx - 0.5 * iu) ** 2 < rad**2] = col
            a[iv, iu] = np.clip(img + rng.normal(0, 1.5, img.shape), 0, 255)
    return LightField([make_slab(nu, nv, ns, nt, name="cartoon")], [a])


@pytest.fixture(scope="module")
def lf() -> LightField:
    return cartoon_lf()


def test_lands_within_5_percent_where_the_ladder_overshoots(lf: LightField, tmp_path: Path
                                                            ) -> None:
    """The old ladder jumps from codebook 64 to 16; a target between them got the k=16 file
    (far above it); the search lands just above it with k=64 and rd_lambda."""
    k64 = compress_lightfield(lf, tmp_path / "a.lfz", ORDERED)
    k16 = compress_lightfield(lf, tmp_path / "b.lfz", ORDERED.with_(codebook=16))
    target = k64.ratio * 1.5
    # the ladder's choice, its only rung reaching the target, is far above it
    assert k16.ratio > 1.5 * target
    res, trials = compress_to_target(lf, tmp_path / "r.lfz", ratio=target,
                                     candidates=[ORDERED, ORDERED.with_(codebook=16)],
                                     budget_s=60)
    assert target <= res.ratio <= 1.05 * target
    assert res.psnr_db > k16.psnr_db + 2.0  # the rate spent where it was asked for
    assert res.settings.rd_lambda > 0  # landed by lambda (k=64 or a refined codebook size)
    assert [t.chosen for t in trials].count(True) == 1
    chosen = next(t for t in trials if t.chosen)
    assert chosen.settings == res.settings and chosen.ratio == pytest.approx(res.ratio)
    assert all(t.time_s >= 0 for t in trials)
    ok = [t for t in trials if t.ratio >= target]
    assert res.psnr_db == pytest.approx(max(t.psnr_db for t in ok))
    # the file is exactly what a plain compression with the chosen settings writes: the
    # cached nearest-codeword candidates give rd_select's choice
    plain = compress_lightfield(lf, tmp_path / "p.lfz", res.settings)
    assert (tmp_path / "r.lfz").read_bytes() == plain.path.read_bytes()
    assert psnr(lf, res.source) == pytest.approx(res.psnr_db)
    assert res.times_s["search"] > 0 and not res.notes


def test_deterministic(lf: LightField, tmp_path: Path) -> None:
    runs = [compress_to_ratio(lf, tmp_path / f"{i}.lfz", 60.0, FAST, candidates=[ORDERED],
                              budget_s=60) for i in range(2)]
    assert (tmp_path / "0.lfz").read_bytes() == (tmp_path / "1.lfz").read_bytes()
    assert runs[0][1] == [{**t, "time_s": runs[0][1][i]["time_s"]}
                          for i, t in enumerate(runs[1][1])]  # the same trials
    assert [t["chosen"] for t in runs[0][1]].count(True) == 1


def test_target_psnr_is_the_smallest_file_reaching_it(lf: LightField, tmp_path: Path) -> None:
    top = compress_lightfield(lf, tmp_path / "a.lfz", ORDERED)
    target = top.psnr_db - 1.0
    res, trials = compress_to_target(lf, tmp_path / "p.lfz", psnr_db=target,
                                     candidates=[ORDERED], budget_s=60)
    assert target <= res.psnr_db <= target + rc.PSNR_TOLERANCE_DB
    assert res.ratio > top.ratio  # lambda bought a smaller file for the spare quality
    assert res.ratio == pytest.approx(max(t.ratio for t in trials if t.psnr_db >= target))
    assert compress_lightfield(lf, tmp_path / "q.lfz", res.settings).path.read_bytes() == \
        (tmp_path / "p.lfz").read_bytes()
    with pytest.raises(TargetError, match=r"no mode reaches 99 dB \(the best gave"):
        compress_to_target(lf, tmp_path / "x.lfz", psnr_db=99.0, candidates=[ORDERED],
                           budget_s=60)
    assert not (tmp_path / "x.lfz").exists()


def test_warp_lands_along_reference_quality(lf: LightField, tmp_path: Path) -> None:
    warp = FAST.with_(mode="warp", codebook=1, ref_spacing=4, ref_quality=90, entropy="ppmd")
    q90 = compress_lightfield(lf, tmp_path / "a.lfz", warp)
    res, trials = compress_to_target(lf, tmp_path / "w.lfz", ratio=q90.ratio * 1.3,
                                     candidates=[warp], budget_s=60)
    assert {t.settings.with_(ref_quality=90) for t in trials} == {warp}  # one knob moved
    assert res.settings.ref_quality < 90 and res.ratio >= q90.ratio * 1.3


def test_unreachable_targets(lf: LightField, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
                             ) -> None:
    def no_work(*a: Any, **k: Any) -> None:
        raise AssertionError("trained before refusing")

    with monkeypatch.context() as m:  # above the header bound: refused before any work
        m.setattr(rc, "prepare", no_work)
        with pytest.raises(RatioError, match=r"no setting reaches 1e\+06:1.*at most"):
            compress_to_target(lf, tmp_path / "x.lfz", ratio=1e6)
        with pytest.raises(TargetError, match="exactly one"):
            compress_to_target(lf, tmp_path / "x.lfz", ratio=2.0, psnr_db=30.0)
        with pytest.raises(RatioError, match="must exceed 1"):
            compress_to_target(lf, tmp_path / "x.lfz", ratio=0.5)
    # within the bound, beyond what the candidate reaches: named after the search
    far = round(0.9 * max_ratio(lf))
    with pytest.raises(RatioError, match=rf"no mode reaches {far}:1 \(the smallest file "
                                         r"gave [\d.]+:1 at [\d.]+ dB, ordered 1x1x2x2 k="):
        compress_to_target(lf, tmp_path / "x.lfz", ratio=far, candidates=[ORDERED],
                           budget_s=60)
    assert not (tmp_path / "x.lfz").exists()


def test_budget_stops_the_search_and_says_so(lf: LightField, tmp_path: Path) -> None:
    res, trials = compress_to_target(lf, tmp_path / "b.lfz", ratio=2.0,
                                     candidates=[ORDERED, ORDERED.with_(codebook=16)],
                                     budget_s=1e-3)
    assert len(trials) == 1 and trials[0].chosen  # the first always runs
    assert any("budget" in n for n in res.notes)
    with pytest.raises(RatioError, match="budget ran out"):
        compress_to_target(lf, tmp_path / "c.lfz", ratio=round(0.9 * max_ratio(lf)),
                           candidates=[ORDERED, ORDERED.with_(codebook=16)], budget_s=1e-3)


def test_default_structures_fit_the_grid(lf: LightField) -> None:
    dense = rc._ordered_structures(lf, CompressionSettings(), "ratio", 40.0)
    assert dense[0].mode == "predictive" and all(s.tile != (1, 1, 2, 2) for s in dense)
    assert dense[0].ref_spacing == 4  # dense references for the lower ratio, sparse higher
    assert rc._ordered_structures(lf, CompressionSettings(), "ratio", 150.0)[0].ref_spacing == 8
    assert rc._ordered_structures(lf, CompressionSettings(), "psnr", 35.0)[0].ref_spacing == 4
    assert rc._ordered_structures(lf, CompressionSettings(), "psnr", 31.0)[0].ref_spacing == 8
    sparse = rc._ordered_structures(synthetic_lf(nv=4, nu=4), CompressionSettings(), "ratio",
                                    40.0)
    assert sparse[0].mode == "ordered" and sparse[0].tile == (1, 1, 2, 2)
    assert all(s.entropy == "ppmd" and s.rd_lambda == 0 for s in dense + sparse)


def test_next_lambda_brackets_and_shrinks() -> None:
    t = rc.Trial(ORDERED, 10.0, 30.0, 0.0, 100)
    p0 = steps.Point(0.0, math.log(10.0), t)
    lam = steps.next_lambda(p0, None, math.log(12.0), [p0], "ratio", 12.0, p0)
    assert lam is not None and lam > 0
    p1 = steps.Point(lam, math.log(14.0), t)  # overshot: inside (0, lam) next
    nxt = steps.next_lambda(p0, p1, math.log(12.0), [p0], "ratio", 12.0, p0)
    assert nxt is not None and 0 < nxt < lam
    flat = steps.Point(2 * lam, math.log(11.0), t)  # saturated: no more lambda to spend
    assert steps.next_lambda(flat, None, math.log(12.0),
                             [p0, steps.Point(lam, math.log(11.0), t), flat], "ratio", 12.0,
                             p0) is None
