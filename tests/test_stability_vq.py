"""Stability of VQ compression (paper section 4): a round trip never adds distortion
beyond the encoder's own. Encode, decode, re-encode the decoded samples with the same
codebooks: for one stage the decoded field is a fixed point (its distortion against the
original does not grow, bound 0), exact and IVF search alike; the file gives back the
encoder's own figure exactly.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np
import pytest
from _stability import Worst, few
from hypothesis import given
from hypothesis import strategies as st
from test_compression import synthetic_lf

from lightslab.compression import CompressionSettings, compress_lightfield, load_lfz, mse
from lightslab.compression._api import _shifts
from lightslab.compression._vqcodec import TiledField, build_source, encode_all
from lightslab.lightfield import LightField

pytestmark = pytest.mark.stability


def re_encode(decoded: LightField, source_codebooks: list[np.ndarray],
              s: CompressionSettings) -> object:
    """Encode ``decoded`` again with the given codebooks (no training)."""
    sr, sc = _shifts(decoded, s)
    tf = TiledField(decoded, s.tile, sr, sc)
    return build_source(tf, source_codebooks, encode_all(tf, source_codebooks, s))


def round_trip(lf: LightField, s: CompressionSettings) -> tuple[float, float, float, float]:
    """``(encoder's mse, file's mse, re-encoded mse against lf, re-encoded against the
    decoded field)``."""
    with tempfile.TemporaryDirectory() as d:
        r = compress_lightfield(lf, Path(d) / "a.lfz", s)
        from_file = load_lfz(Path(d) / "a.lfz")
    decoded = from_file.to_lightfield()
    cbs = [stage.codebook for stage in from_file.stages]
    again = re_encode(decoded, cbs, s)
    return r.mse, mse(lf, from_file), mse(lf, again), mse(decoded, again)  # type: ignore[arg-type]


TILES = st.sampled_from([(2, 2, 2, 2), (1, 1, 2, 2), (1, 2, 2, 2), (2, 2, 1, 1), (1, 1, 4, 4)])


def test_one_stage_round_trip_is_a_fixed_point(record_error) -> None:
    """Bound: one-stage VQ (paper, ordered, ycc; exact and IVF search; any tile shape and
    codebook size): re-encoding the decoded field with the same codebook changes nothing
    (distortion growth 0, decoded-vs-re-encoded MSE 0), and the file's samples have
    exactly the encoder's MSE."""
    growth, fixed, file_err = Worst(), Worst(), Worst()

    @few(12)
    @given(seed=st.integers(0, 1000), tile=TILES, k=st.sampled_from([4, 64, 200]),
           mode=st.sampled_from(["paper", "ordered", "ycc"]),
           search=st.sampled_from(["exact", "ivf"]))
    def prop(seed: int, tile: tuple[int, int, int, int], k: int, mode: str, search: str) -> None:
        lf = synthetic_lf(nv=4, nu=4, nt=12, ns=12, seed=seed)
        s = CompressionSettings(mode=mode, tile=tile, codebook=k, niter=4, search=search,  # type: ignore[arg-type]
                                train_fraction=1.0, seed=seed)
        own, in_file, again, drift = round_trip(lf, s)
        file_err.observe(abs(in_file - own))
        growth.observe(again - own)
        fixed.observe(drift)
        assert file_err.value <= 0 and growth.value <= 0 and fixed.value <= 0

    with record_error.measure("1-stage VQ: re-encode growth in MSE", 0.0, growth, "level^2"):
        prop()
    record_error("1-stage VQ: decoded vs re-encoded MSE", fixed.value, 0.0, "level^2")
    record_error("file MSE vs encoder's own", file_err.value, 0.0, "level^2")


@pytest.mark.xfail(
    strict=True,
    reason="greedy residual VQ is not idempotent: for a decoded tile c1[i] + c2[j], the "
    "nearest first-stage codeword can be another c1[i'] and no c2 word then reaches the "
    "tile again (measured: MSE +7.3 % on seed 3, +3.5 % on seed 1)",
)
def test_two_stage_round_trip_does_not_grow_distortion(record_error) -> None:
    """Bound: residual (two-stage) VQ, seeds 0..3: re-encoding the decoded field with the
    same two codebooks grows its MSE against the original by at most 0 (relative)."""
    worst = Worst()
    for seed in range(4):
        lf = synthetic_lf(nv=4, nu=4, nt=16, ns=16, seed=seed)
        s = CompressionSettings(mode="residual", codebook=32, codebook2=8, niter=4)
        own, in_file, again, _ = round_trip(lf, s)
        assert in_file == own
        worst.observe((again - own) / own, seed)
    record_error("2-stage VQ: re-encode growth in MSE (relative)", worst.value, 0.0)
