"""The sources subpackage: the table of fetch layouts, ``fetch_many(out=...)`` on every batch
path, and the kernel cache key following the sources of the modules a kernel inlines."""

from __future__ import annotations

import sys
import types
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from numba.core.registry import CPUDispatcher
from test_compression import FAST, synthetic_lf

from lightslab.compression import compress_lightfield, load_lfz
from lightslab.lightfield import VQSource, unpack_rgb
from lightslab.lightfield import sources as sources_pkg
from lightslab.lightfield.sources import LAYOUTS, _dispatch, _vq

# (mode, tile, extra settings, cells refused, layout read): every batch path of fetch_many
CASES = [
    ("paper", (2, 2, 2, 2), {}, False, "paper_2222"),
    ("ordered", (1, 1, 2, 2), {}, False, "paper_1122"),
    ("residual", (2, 2, 2, 2), {}, False, "product_2222"),
    ("ordered", (1, 3, 3, 2), {}, False, "tables"),
    ("ordered", (1, 2, 4, 2), {}, False, "pow2"),
    ("predictive", (2, 2, 2, 2), {"max_disparity": 1.0}, False, "cells_2x2"),
    ("predictive", (2, 2, 2, 2), {"max_disparity": 1.0}, True, "warped_2222"),
    ("warp", (2, 2, 2, 2), {"max_disparity": 1.0}, False, "prediction_only"),
]


@pytest.fixture(scope="module")
def lf() -> Any:
    return synthetic_lf(nv=4, nu=4, nt=12, ns=10, n_slabs=2)


def _source(lf: Any, tmp_path: Path, monkeypatch: Any, mode: str, tile: Any, extra: Any,
            no_cells: bool) -> VQSource:
    res = compress_lightfield(lf, tmp_path / f"{mode}.lfz", FAST.with_(mode=mode, tile=tile,
                                                                        **extra))
    with monkeypatch.context() as m:
        if no_cells:
            m.setattr(_vq.VQSource, "_cell_parts", lambda self, warp: None)
        src = load_lfz(res.path)
        src.packed_fetch  # noqa: B018 - chooses the layout under the patch
    return src


def _disk_cached(kernel: Any) -> bool:
    """``@njit(cache=True)``: numba gives such a dispatcher a file-backed cache."""
    return type(kernel._cache).__name__ == "FunctionCache"


def _queries(src: VQSource, n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    dims = np.array([s.shape for s in src.slabs], np.int64)
    k = rng.integers(0, len(dims), n)
    return np.stack([k, *((rng.random(n) * dims[k, j]).astype(np.int64) for j in range(4))],
                    axis=1)


@pytest.mark.parametrize(("mode", "tile", "extra", "no_cells", "layout"), CASES)
def test_layout_table_and_fetch_many_out(lf: Any, tmp_path: Path, monkeypatch: Any, mode: str,
                                         tile: Any, extra: Any, no_cells: bool,
                                         layout: str) -> None:
    src = _source(lf, tmp_path, monkeypatch, mode, tile, extra, no_cells)
    # the layout named is the table's entry, and its fetches are what the source reads
    assert src.fetch_layout == layout
    spec = LAYOUTS[layout]
    assert src.packed_fetch is spec.fetch
    assert src.numba_fetch is (spec.lanes_fetch or spec.fetch)
    assert src.numba_fetch_lanes == (spec.lanes_fetch is not None)
    decoded = [src.decode_slab(k) for k in range(len(src.slabs))]
    out = np.full(500, 0xDEADBEEF, np.uint32)
    for seed in (1, 2):  # one array, filled again for a second batch
        q = _queries(src, 500, seed)
        want = np.stack([decoded[int(k)][v, u, r, c] for k, v, u, r, c in q])
        got = src.fetch_many(q, out=out)
        assert got is out
        assert np.array_equal(unpack_rgb(out), want)
        assert np.array_equal(src.fetch_many(q), out)  # and without out, the same values
        assert np.array_equal(unpack_rgb(src.fetch_many(q, check=False, out=out)), want)
    # samples outside a slab still raise, naming the row, with an out array given
    bad = _queries(src, 10, 3)
    bad[7, 3] = src.slabs[int(bad[7, 0])].shape[2]
    with pytest.raises(IndexError, match="sample row 7"):
        src.fetch_many(bad, out=np.empty(10, np.uint32))


@pytest.fixture(scope="module")
def uneven() -> Any:
    """Two slabs of different shapes: the per-slab loops, not the one-shape ones."""
    from lightslab.lightfield import LightField

    a, b = synthetic_lf(nv=4, nu=4, nt=12, ns=10), synthetic_lf(nv=3, nu=5, nt=8, ns=14, seed=1)
    return LightField([a.slabs[0], b.slabs[0]], [a.samples[0], b.samples[0]])


# (mode, tile, layout, which of packed_src is the per-slab table, its width column)
ONE_SHAPE = [("predictive", (2, 2, 2, 2), "cells_2x2", 2, 6),
             ("warp", (2, 2, 2, 2), "prediction_only", -1, 4),
             ("ordered", (1, 2, 4, 2), "pow2", 2, None)]


@pytest.mark.parametrize(("mode", "tile", "layout", "table_at", "width"), ONE_SHAPE)
@pytest.mark.parametrize("shapes", ["uniform", "uneven"])
def test_one_shape_and_per_slab_loops_read_the_same(lf: Any, uneven: Any, tmp_path: Path,
                                                     monkeypatch: Any, mode: str, tile: Any,
                                                     layout: str, table_at: int,
                                                     width: int | None, shapes: str) -> None:
    """The batch loops for slabs of one shape (tables hoisted, slab offsets by a stride) and
    the per-slab ones both read what the decode gives, and the stride is found only where
    it holds."""
    from lightslab.lightfield.sources import _batch

    field = lf if shapes == "uniform" else uneven
    src = _source(field, tmp_path, monkeypatch, mode, tile, {"max_disparity": 1.0}, False)
    assert src.fetch_layout == layout
    dims = np.array([s.shape for s in src.slabs], np.int64)
    table = src.packed_src[table_at]
    stride = _batch.slab_stride(table, dims, width)
    assert (stride is None) == (shapes == "uneven")
    if stride is not None:
        assert stride > 0 and np.array_equal(table[:, 0], table[0, 0] + stride * np.arange(2))
    decoded = [src.decode_slab(k) for k in range(len(src.slabs))]
    q = _queries(src, 3000, 5)
    want = np.stack([decoded[int(k)][v, u, r, c] for k, v, u, r, c in q])
    assert np.array_equal(unpack_rgb(src.fetch_many(q)), want)
    # a sample past the last row of the smaller slab (inside the bigger one's) is refused
    bad = q[:10].copy()
    bad[4] = (1, 0, 0, src.slabs[1].shape[2], 0)
    with pytest.raises(IndexError, match="sample row 4"):
        src.fetch_many(bad)


def test_fetch_many_refuses_an_out_array_that_does_not_fit(lf: Any, tmp_path: Path,
                                                           monkeypatch: Any) -> None:
    src = _source(lf, tmp_path, monkeypatch, "paper", (2, 2, 2, 2), {}, False)
    q = _queries(src, 8, 0)
    for out, what in ((np.empty(8, np.uint64), "uint64"), (np.empty(7, np.uint32), r"\(7,\)"),
                      (np.empty((8, 1), np.uint32), r"\(8, 1\)"),
                      (np.empty(16, np.uint32)[::2], "not contiguous"),
                      ([0] * 8, "list")):
        with pytest.raises(ValueError, match=r"out must be a writable, contiguous \(8,\) uint32.*"
                                             + what):
            src.fetch_many(q, out=out)  # type: ignore[arg-type]
    ro = np.empty(8, np.uint32)
    ro.flags.writeable = False
    with pytest.raises(ValueError, match="read-only"):
        src.fetch_many(q, out=ro)


def test_layout_fetches_are_cached_kernels_of_the_package() -> None:
    """Each layout's fetches are disk-cached numba kernels of the sources package."""
    for name, spec in LAYOUTS.items():
        for f in (spec.fetch, spec.lanes_fetch):
            if f is None:
                continue
            assert _disk_cached(f), name
            assert f.py_func.__module__.startswith("lightslab.lightfield.sources."), name


def test_kernels_are_cached_and_not_exported() -> None:
    """Every numba kernel of the subpackage keeps numba's disk cache (``cache=True``), and
    none is exported from ``lightslab.lightfield`` (only the tagged dispatch is)."""
    import lightslab.lightfield as lightfield

    for mod_name, mod in sorted(sys.modules.items()):
        if not mod_name.startswith("lightslab.lightfield.sources.") or mod is None:
            continue
        for name, obj in vars(mod).items():
            if isinstance(obj, CPUDispatcher) and obj.py_func.__module__ == mod_name:
                assert _disk_cached(obj), f"{mod_name}.{name}"
    exported = {n: getattr(lightfield, n) for n in lightfield.__all__}
    kernels = [n for n, v in exported.items() if isinstance(v, CPUDispatcher)]
    assert kernels == [], f"numba kernels exported from lightslab.lightfield: {kernels}"
    assert not hasattr(sources_pkg, "fetch_vq_2222")


def test_kernel_cache_key_follows_the_inlined_modules(tmp_path: Path,
                                                      monkeypatch: Any) -> None:
    """A fetch module's tag (and a kernel stamp) changes when a module it names in
    ``_NUMBA_DEPS`` changes, so a cached kernel is never reused with stale inlined code."""
    dep_file, fetch_file = tmp_path / "dep.py", tmp_path / "fetchmod.py"
    dep_file.write_text("X = 1\n")
    fetch_file.write_text("Y = 1\n")
    dep = types.ModuleType("fake_dep")
    dep.__file__ = str(dep_file)
    fetch_mod = types.ModuleType("fake_fetch")
    fetch_mod.__file__ = str(fetch_file)
    fetch_mod._NUMBA_DEPS = ("fake_dep",)  # type: ignore[attr-defined]
    monkeypatch.setitem(sys.modules, "fake_dep", dep)
    monkeypatch.setitem(sys.modules, "fake_fetch", fetch_mod)
    digest = _dispatch.module_digest.__wrapped__  # uncached: the files change below
    before = digest("fake_fetch")
    dep_file.write_text("X = 2\n")
    after = digest("fake_fetch")
    assert before != after
    fetch_file.write_text("Y = 2\n")
    assert digest("fake_fetch") not in (before, after)
    stamp = _dispatch.kernel_stamp("lightslab.lightfield.sources._cells")
    assert stamp.dtype.names is not None and stamp.dtype.names[0].startswith("deps@")
