"""Rendering straight from a .lfz (stage-2 dequantisation inside the renderer).

The viewer's kernels compile once per sample-source kind (tens of seconds), so this file
renders one VQ kind per test: single-stage (4D and the paper's 2D tiles), residual and
predictive.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from test_compression import FAST, load_benchmark, synthetic_lf

from lightslab.compression import compress_lightfield, load_lfz
from lightslab.lightfield import RawSource


@pytest.mark.parametrize(("mode", "tile"), [
    ("ordered", (2, 2, 2, 2)), ("ordered", (1, 1, 2, 2)), ("residual", (2, 2, 2, 2)),
    ("predictive", (2, 2, 2, 2)),
])
def test_render_from_lfz_equals_render_from_decompressed(tmp_path: Path, mode: str,
                                                         tile: tuple[int, int, int, int]) -> None:
    from lightslab.viewer import render_camera

    bench = load_benchmark()
    lf = synthetic_lf(nv=4, nu=4, nt=32, ns=32, n_slabs=2)
    res = compress_lightfield(lf, tmp_path / f"{mode}.lfz", FAST.with_(mode=mode, tile=tile))
    src = load_lfz(res.path)
    dec = src.to_lightfield()
    cam = bench.bench_camera(lf, size=48)
    a = render_camera(src, cam, mode="uvst")
    b = render_camera(RawSource.from_lightfield(dec), cam, mode="uvst")
    assert a.std() > 1.0  # the camera sees the slab
    assert np.array_equal(a, b)
