"""Rendering straight from a .lfz (stage-2 dequantisation inside the renderer).

The viewer's kernels compile once per sample-source kind (tens of seconds), so this file
renders one VQ kind per test: single-stage (4D and the paper's 2D tiles), residual,
predictive (four-tap and warped prediction) and warp.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest
from test_compression import FAST, load_benchmark, synthetic_lf

from lightslab.compression import compress_lightfield, load_lfz
from lightslab.lightfield import RawSource
from lightslab.lightfield.sources import _vq


@pytest.mark.parametrize(("mode", "tile", "extra", "kind"), [
    ("ordered", (2, 2, 2, 2), {}, "fetch_vq_2222"),
    ("ordered", (1, 1, 2, 2), {}, "fetch_vq_1122"),
    ("residual", (2, 2, 2, 2), {}, "fetch_vq_2222"),
    ("predictive", (2, 2, 2, 2), {}, "fetch_vqpc22_lanes"),  # warped prediction in cells
    ("predictive", (1, 2, 4, 2), {"phase_step": 2}, "fetch_vqpc_lanes"),
    ("predictive", (2, 2, 2, 2), {"no_cells": True}, "fetch_vqpw2222_lanes"),
    ("predictive", (1, 2, 2, 2), {"no_cells": True}, "fetch_vqpw_lanes"),
    ("predictive", (2, 2, 2, 2), {"four_tap": True}, "fetch_vqp1_pow2_lanes"),
    ("warp", (2, 2, 2, 2), {"max_disparity": 1.0}, "fetch_pw_lanes"),
])
def test_render_from_lfz_equals_render_from_decompressed(
        tmp_path: Path, monkeypatch: Any, mode: str, tile: tuple[int, int, int, int],
        extra: dict[str, Any], kind: str) -> None:
    from lightslab.viewer import render_camera

    bench = load_benchmark()
    lf = synthetic_lf(nv=4, nu=4, nt=32, ns=32, n_slabs=2)
    extra = dict(extra)
    if extra.pop("four_tap", False):  # no memory budget for the warped form
        monkeypatch.setattr(_vq, "WARP_BYTES_PER_SAMPLE", 0)
        monkeypatch.setattr(_vq, "WARP_MIN_BUDGET", 0)
    if extra.pop("no_cells", False):  # phase images and pointers, without cells
        monkeypatch.setattr(_vq.VQSource, "_cell_parts", lambda self, warp: None)
    res = compress_lightfield(lf, tmp_path / f"{mode}.lfz",
                              FAST.with_(mode=mode, tile=tile, **extra))
    src = load_lfz(res.path)
    assert src.numba_fetch.py_func.__name__ == kind
    dec = src.to_lightfield()
    cam = bench.bench_camera(lf, size=48)
    a = render_camera(src, cam, mode="uvst")
    b = render_camera(RawSource.from_lightfield(dec), cam, mode="uvst")
    assert a.std() > 1.0  # the camera sees the slab
    assert np.array_equal(a, b)
